// The least a three.js page must do: load three, make a WebGL context, draw empty
// frames. Its ready time and frame rate are the raw limits under the viewer's.
import * as THREE from "three";

const canvas = document.getElementById("view");
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false });
renderer.setSize(canvas.clientWidth, canvas.clientHeight, false);
const camera = new THREE.PerspectiveCamera(45, canvas.clientWidth / canvas.clientHeight, 0.05, 60);
const scene = new THREE.Scene();
let frames = 0, windowStart = 0;
window.fps = 0;
function draw(now) {
  renderer.render(scene, camera);
  if (window.readyMs === undefined) { window.readyMs = performance.now(); windowStart = now; }
  frames += 1;
  window.framesDrawn = (window.framesDrawn || 0) + 1;   // all frames drawn (the bench's CPU per frame)
  if (now - windowStart >= 1000) { window.fps = frames * 1000 / (now - windowStart); frames = 0; windowStart = now; }
  requestAnimationFrame(draw);
}
requestAnimationFrame(draw);
