// Live play: the pointer (or the arrow keys) moves the person's paddle on the server,
// which runs the physics and sends every frame back; nothing is simulated here.
const KEY_STEP = 0.08;   // pointer units per arrow-key press

export class Live {
  constructor(world, onStatus) {
    this.world = world;
    this.onStatus = onStatus;
    this.socket = null;
    this.seq = 0;
    this.pending = new Map();   // seq -> input time (performance.now clock), until drawn
    this.unanswered = new Map(); // seq -> input time, until the server's answer
    this.latencies = [];        // ms from a pointer event to the frame that draws its paddle
    this.acks = [];             // ms from a pointer event to the server's answer (the network part)
    this.shown = null;          // seq of the paddle pose waiting to be drawn
    this.pointer = [0, 0];
    this.trail = [];
    this.last = null;           // last frame message
    this.paddleQuat = null;
  }

  start() {
    return new Promise((resolve) => {
      this.socket = new WebSocket(`ws://${location.host}/ws`);
      this.socket.onopen = () => this.send({ type: "live" });
      this.socket.onmessage = (event) => {
        const m = JSON.parse(event.data);
        if (m.type === "live") { this.paddleQuat = m.paddle_quat; this.map = m.pointer_map; resolve(m); }
        else this.receive(m);
      };
    });
  }

  stop() { if (this.socket) this.socket.close(); this.socket = null; }

  send(message) { if (this.socket && this.socket.readyState === 1) this.socket.send(JSON.stringify(message)); }

  receive(m) {
    const w = this.world;
    if (m.type === "paddle") {
      this.paddleX = m.pos[0];
      // the server's blade (with the swing's push) for the latest pointer; an older answer
      // would pull the blade drawn for a newer one back
      if (m.seq === this.seq) { w.setPaddle(m.pos, this.paddleQuat); this.shown = m.seq; }
      if (this.unanswered.has(m.seq)) {
        this.acks.push(performance.now() - this.unanswered.get(m.seq));
        for (const seq of this.unanswered.keys()) if (seq <= m.seq) this.unanswered.delete(seq);
      }
    } else if (m.type === "frame") {
      this.last = m;
      this.paddleX = m.paddle[0];
      w.setPoses(m.poses, 0);
      const b = 7 * w.doc.ball_body;
      this.trail.push(m.poses.slice(b, b + 3));
      if (this.trail.length > 24) this.trail.shift();
      w.setTrail(this.trail);
      if (m.seq >= (this.shown ?? -1)) w.setPaddle(m.paddle, this.paddleQuat);
      this.onStatus(m);
    } else if (m.type === "saved" || m.type === "error") {
      this.onStatus(m);
    }
  }

  // called once per animation frame, after the frame was drawn
  afterRender(now) {
    if (this.shown !== null && this.pending.has(this.shown)) {
      this.latencies.push(now - this.pending.get(this.shown));
      for (const seq of this.pending.keys()) if (seq <= this.shown) this.pending.delete(seq);
    }
  }

  movePointer(u, v, time) {
    this.pointer = [Math.max(-1, Math.min(1, u)), Math.max(-1, Math.min(1, v))];
    this.seq += 1;
    this.pending.set(this.seq, time);
    this.unanswered.set(this.seq, time);
    this.send({ type: "pointer", u: this.pointer[0], v: this.pointer[1], seq: this.seq });
    // drawn at once where the server's map puts it (across and up; the distance from the
    // net is the swing's, the server's last): the next frame shows it, with no round trip
    const map = this.map;
    if (map) {
      const [u1, v1] = this.pointer;
      const z = map.reach_z[0] + (v1 + 1) / 2 * (map.reach_z[1] - map.reach_z[0]);
      this.world.setPaddle([this.paddleX ?? map.plane_x, -u1 * map.reach_y, z], this.paddleQuat);
      this.shown = this.seq;
    }
  }

  bind(canvas) {
    canvas.addEventListener("pointermove", (e) => {
      const r = canvas.getBoundingClientRect();
      this.movePointer(2 * (e.clientX - r.left) / r.width - 1, 1 - 2 * (e.clientY - r.top) / r.height, e.timeStamp);
    });
    canvas.addEventListener("pointerdown", () => this.send({ type: "swing", on: true }));
    canvas.addEventListener("pointerup", () => this.send({ type: "swing", on: false }));
  }

  // A gamepad, where the browser has one: left stick = pointer, A (button 0) = swing,
  // Start (button 9) = serve. Polled once per frame (the Gamepad API has no move events).
  pollGamepad(now) {
    const pad = navigator.getGamepads ? [...navigator.getGamepads()].find((p) => p) : null;
    if (!pad) return;
    const [u, v] = [pad.axes[0] || 0, -(pad.axes[1] || 0)];
    if (Math.abs(u - this.pointer[0]) > 0.01 || Math.abs(v - this.pointer[1]) > 0.01) this.movePointer(u, v, now);
    const swing = Boolean(pad.buttons[0] && pad.buttons[0].pressed);
    if (swing !== this.padSwing) { this.padSwing = swing; this.send({ type: "swing", on: swing }); }
    const start = Boolean(pad.buttons[9] && pad.buttons[9].pressed);
    if (start && !this.padStart) this.send({ type: "serve" });
    this.padStart = start;
  }

  key(e, down) {
    const arrows = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, 1], ArrowDown: [0, -1] };
    if (e.key in arrows && down) {
      const [du, dv] = arrows[e.key];
      this.movePointer(this.pointer[0] + du * KEY_STEP, this.pointer[1] + dv * KEY_STEP, e.timeStamp);
    } else if (e.key === " ") this.send({ type: "swing", on: down });
    else if (!down) return false;
    else if (e.key === "Enter") this.send({ type: "serve" });
    else if (e.key === "r" || e.key === "R") this.send({ type: "restart" });
    else if (e.key === "s" || e.key === "S") this.send({ type: "save" });
    else return false;
    return true;
  }
}
