// Wires the page: the world, replay and live play, the controls, and window.viewer
// (what the tests read: ready time, frame rate, latencies, the ball on screen).
import { World } from "./scene.js";
import { Replay } from "./replay.js";
import { Live } from "./live.js";

const $ = (id) => document.getElementById(id);
const getJSON = async (url) => { const r = await fetch(url); const doc = await r.json(); if (!r.ok) throw new Error(doc.error); return doc; };

const marks = { module: performance.now() };   // ms since navigation start, per loading phase
const canvas = $("view");
const sceneDoc = await getJSON("/api/scene");
marks.scene = performance.now();
const world = new World(canvas, sceneDoc);
marks.world = performance.now();
const replay = new Replay(world);
const live = new Live(world, onLiveStatus);
live.bind(canvas);
let mode = "replay";
const stats = { frames: 0, fps: 0, windowStart: performance.now(), windowFrames: 0, intervals: [], lastText: 0, renderMs: 0 };

function setText(id, text) { const e = $(id); if (e.textContent !== text) e.textContent = text; }

function onLiveStatus(m) {
  if (m.type === "frame") {
    setText("score", `agent ${m.score[0]} : ${m.score[1]} you`);
    setText("message", `${m.message}   (returns ${m.returns})`);
  } else if (m.type === "saved") {
    setText("message", `saved ${m.file}`);
    loadArtifactList(m.id);
  } else setText("message", m.text);
}

async function loadArtifactList(select) {
  const list = await getJSON("/api/artifacts");
  const menu = $("artifact");
  menu.replaceChildren(...list.map((a) => new Option(`${a.kind}: ${a.title}`, a.id)));
  if (select !== undefined) menu.value = String(select);
  return list;
}

async function openArtifact(id) {
  const track = await getJSON(`/api/track?id=${id}`);
  replay.load(track);
  $("artifact").value = String(id);
  setText("score", "");   // a track without a score must not show the last one's
  $("export").hidden = track.kind !== "rally_recording";
  $("scrub").max = String(track.n_frames - 1);
  setText("message", track.title);
  return track;
}

async function setMode(next) {
  mode = next;
  $("mode").value = next;
  $("replay-controls").hidden = next !== "replay";
  $("live-controls").hidden = next !== "live";
  world.controls.enabled = next === "replay";   // in live play the pointer is the paddle
  if (next === "live") {
    world.showPlayers(true);
    world.showOpponent(false);
    world.setMarkers(0, []);
    world.ball.visible = world.trail.visible = true;
    world.setView("end");
    await live.start();
  } else {
    live.stop();
    setText("score", "");
    world.setView("side");
  }
}

$("mode").onchange = (e) => setMode(e.target.value);
$("artifact").onchange = (e) => openArtifact(e.target.value);
$("play").onclick = () => { replay.playing = !replay.playing; };
$("speed").onchange = (e) => { replay.speed = Number(e.target.value); };
$("scrub").oninput = (e) => { replay.playing = false; replay.seek(Number(e.target.value)); };
$("export").onclick = () => {   // the server renders the recording (MuJoCo) and writes the MP4 under --out
  const socket = new WebSocket(`ws://${location.host}/ws`);
  setText("message", "exporting to MP4 ...");
  socket.onopen = () => socket.send(JSON.stringify({ type: "export", id: Number($("artifact").value) }));
  socket.onmessage = (event) => {
    const m = JSON.parse(event.data);
    setText("message", m.type === "exported" ? `wrote ${m.file}` : m.text);
    socket.close();
  };
};
$("serve").onclick = () => live.send({ type: "serve" });
$("restart").onclick = () => live.send({ type: "restart" });
$("save").onclick = () => live.send({ type: "save" });
for (const b of document.querySelectorAll("[data-view]")) b.onclick = () => world.setView(b.dataset.view);

window.addEventListener("keydown", (e) => {
  if (mode === "live" && live.key(e, true)) { e.preventDefault(); return; }
  if (mode !== "replay" || !replay.track) return;
  if (e.key === " ") replay.playing = !replay.playing;
  else if (e.key === "ArrowRight") { replay.playing = false; replay.seek(replay.frame + 1); }
  else if (e.key === "ArrowLeft") { replay.playing = false; replay.seek(Math.max(0, replay.frame - 1)); }
  else if (e.key in { 1: 0, 2: 0, 3: 0 }) world.setView(["side", "end", "broadcast"][Number(e.key) - 1]);
  else return;
  e.preventDefault();
});
window.addEventListener("keyup", (e) => { if (mode === "live") live.key(e, false); });
window.addEventListener("resize", () => world.resize());

// Resolution: ?scale=0.5 draws at half the pixels per side; by default (auto) the page
// lowers it by itself, a quarter at a time down to half, while it draws under 55 frames/s
// (a software GL, or a busy CPU: the pixels are most of a frame's cost there), and
// never raises it again (going back and forth would flicker).
const scaleParam = new URLSearchParams(location.search).get("scale");
function adaptResolution() {
  const ratio = world.renderer.getPixelRatio();
  if (scaleParam === null && stats.fps < 55 && ratio > 0.5) {
    world.renderer.setPixelRatio(Math.max(0.5, ratio - 0.25));
    world.resize();
  }
}
if (scaleParam !== null) world.renderer.setPixelRatio(Math.min(1, Math.max(0.25, Number(scaleParam) || 1)));

let previous = performance.now();
function animate(now) {
  const dt = Math.min(0.5, (now - previous) / 1000);   // keeps to the clock down to 2 frames/s; no leap after a hidden tab
  stats.intervals.push(now - previous);   // ms between drawn frames: the floor under any latency
  if (stats.intervals.length > 240) stats.intervals.shift();
  previous = now;
  if (mode === "replay") {
    const k = replay.advance(dt);
    if (k >= 0 && now - stats.lastText > 100) {   // the controls' text at 10 Hz: each update costs a layout
      stats.lastText = now;
      $("scrub").value = String(k);
      setText("clock", `${(k / replay.track.fps).toFixed(2)} s`);
      const score = replay.score();
      if (score) setText("score", `agent ${score[0]} : ${score[1]} ${replay.track.hide_opponent ? "person" : "opponent"}`);
      const label = replay.label();
      if (label) setText("message", `${replay.track.title}: ${label}`);
    }
  } else live.pollGamepad(now);
  world.controls.update();
  const drawStart = performance.now();
  world.render();
  stats.renderMs = 0.9 * stats.renderMs + 0.1 * (performance.now() - drawStart);   // the page's own share of a frame
  if (mode === "live") live.afterRender(performance.now());
  stats.frames += 1;
  stats.windowFrames += 1;
  if (now - stats.windowStart >= 1000) {
    stats.fps = stats.windowFrames * 1000 / (now - stats.windowStart);
    stats.windowStart = now;
    stats.windowFrames = 0;
    adaptResolution();
  }
  requestAnimationFrame(animate);
}

world.resize();
window.viewer = { world, replay, live, stats, marks, setMode, openArtifact, loadArtifactList, readyMs: null,
                  get mode() { return mode; } };
const list = await loadArtifactList();
requestAnimationFrame((now) => {
  animate(now);
  window.viewer.readyMs = marks.ready = performance.now();   // since navigation start: the world drawn, the list filled
  if (list.length) openArtifact(list[0].id);
});
