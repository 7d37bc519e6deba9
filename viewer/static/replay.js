// Replay of one track (frames the server computed): play, pause, speed, scrubbing.
export class Replay {
  constructor(world) {
    this.world = world;
    this.track = null;
    this.time = 0;          // s into the track
    this.playing = false;
    this.speed = 1;
    this.frame = -1;
    this.blend = 0;
    this.pose = null;     // the blended pose drawn between two frames
  }

  load(track) {
    this.track = track;
    this.time = 0;
    this.frame = -1;
    this.pose = new Float64Array(7 * track.n_bodies);
    this.playing = true;
    this.world.paddle.visible = false;
    this.world.ball.visible = track.show_ball;
    this.world.trail.visible = track.show_ball;
    this.world.showPlayers(!track.hide_players);
    if (!track.hide_players) this.world.showOpponent(!track.hide_opponent);
    this.world.setMarkers(track.points ? track.n_points : 0, track.bones || [], track.marker_size || 0.04);
  }

  get duration() { return this.track ? (this.track.n_frames - 1) / this.track.fps : 0; }

  seek(frame) { this.time = frame / this.track.fps; }

  // advance by dt seconds of wall time; returns the frame shown (the track's frame at or
  // before the time: between two frames the poses are blended, so a 30 Hz track plays as
  // smooth motion at the display's rate rather than each frame drawn twice)
  advance(dt) {
    const t = this.track;
    if (!t) return -1;
    if (this.playing) {
      this.time += dt * this.speed;
      if (this.time > this.duration) this.time = 0;   // loop
    }
    const at = Math.min(t.n_frames - 1, Math.max(0, this.time * t.fps));
    const k = Math.min(t.n_frames - 1, Math.floor(at + 1e-6));   // 1e-6: seek(k) lands on k, not just under it
    const blend = k < t.n_frames - 1 ? Math.max(0, at - k) : 0;
    if (k !== this.frame || blend !== this.blend) this.show(k, blend);
    return k;
  }

  show(k, blend = 0) {
    const t = this.track, w = this.world, stride = 7 * t.n_bodies;
    const still = t.poses.length === stride;   // one pose for every frame (a capture's track)
    const at = (j) => (still ? 0 : j * stride);
    const between = blend >= 1e-3;             // drawn between frames k and k + 1
    const posesBetween = between && !still;
    this.frame = k;
    this.blend = blend;
    if (posesBetween) w.setPoses(blendPoses(t.poses, at(k), at(k + 1), stride, blend, this.pose), 0);
    else w.setPoses(t.poses, at(k));
    if (t.points) {
      const n = 3 * t.n_points;
      if (between) w.moveMarkers(lerp(t.points, n * k, n * (k + 1), n, blend), 0);
      else w.moveMarkers(t.points, n * k);
    }
    const ball = 7 * w.doc.ball_body;
    const ballAt = (j) => t.poses.slice(at(j) + ball, at(j) + ball + 3);
    const trail = [posesBetween ? this.pose.slice(ball, ball + 3) : ballAt(k)];   // back from the frame shown, up to a jump (a new serve)
    for (let j = k; j >= Math.max(0, k - 23); j--) {
      const p = ballAt(j), q = trail[0];
      if (Math.hypot(p[0] - q[0], p[1] - q[1], p[2] - q[2]) > JUMP) break;
      if (j < k || between) trail.unshift(p);
    }
    w.setTrail(trail);
    if (t.paddle) {
      const p = posesBetween ? blendPoses(t.paddle, 7 * k, 7 * k + 7, 7, blend) : t.paddle.slice(7 * k, 7 * k + 7);
      w.setPaddle(p.slice(0, 3), p.slice(3, 7));
    }
  }

  score() {   // [agent, opponent] at the frame shown, or null
    const t = this.track;
    return t && t.score ? [t.score[2 * this.frame], t.score[2 * this.frame + 1]] : null;
  }

  label() {   // the latest event label at or before the frame shown
    let text = "";
    for (const l of (this.track ? this.track.labels : [])) if (l.frame <= this.frame) text = l.text;
    return text;
  }
}

const JUMP = 0.5;   // m between two frames: a reset (a new serve), drawn as a cut, not blended

// poses at offsets a and b (7 numbers a body: x y z qw qx qy qz) blended by s in [0, 1]:
// positions linearly, orientations by normalised lerp on the nearer hemisphere
function blendPoses(poses, a, b, length, s, out = new Float64Array(length)) {
  for (let i = 0; i < length; i += 7) {
    const jump = Math.hypot(poses[b + i] - poses[a + i], poses[b + i + 1] - poses[a + i + 1],
                            poses[b + i + 2] - poses[a + i + 2]) > JUMP;
    const w = jump ? 0 : s;
    for (let c = 0; c < 3; c++) out[i + c] = poses[a + i + c] + w * (poses[b + i + c] - poses[a + i + c]);
    let dot = 0;
    for (let c = 3; c < 7; c++) dot += poses[a + i + c] * poses[b + i + c];
    const sign = dot < 0 ? -1 : 1;
    let norm = 0;
    for (let c = 3; c < 7; c++) {
      out[i + c] = (1 - w) * poses[a + i + c] + w * sign * poses[b + i + c];
      norm += out[i + c] * out[i + c];
    }
    norm = Math.sqrt(norm) || 1;
    for (let c = 3; c < 7; c++) out[i + c] /= norm;
  }
  return out;
}

function lerp(values, a, b, length, s) {
  const out = new Float64Array(length);
  for (let i = 0; i < length; i++) out[i] = values[a + i] + s * (values[b + i] - values[a + i]);
  return out;
}
