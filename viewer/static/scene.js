// The 3D world drawn from the server's description: one group per MuJoCo body,
// the geoms inside it; every frame only moves the groups (poses come from the server).
import * as THREE from "three";
import { OrbitControls } from "three/orbit";

const TRAIL = 24;   // ball positions kept in the trail

export const VIEWS = {   // camera position and target, table frame (z up), m
  side: [[0.0, -4.4, 1.3], [0, 0, -0.15]],
  end: [[4.3, 0.0, 1.0], [-0.3, 0, -0.1]],        // behind the person's end (live play)
  broadcast: [[-5.6, 0.0, 2.7], [0.4, 0, -0.2]],  // high behind the agent's end
};

function geometryOf(geom) {
  const s = geom.size;
  let g;
  switch (geom.type) {
    case "box": return new THREE.BoxGeometry(2 * s[0], 2 * s[1], 2 * s[2]);
    case "sphere": return new THREE.SphereGeometry(s[0], 16, 12);
    case "ellipsoid": g = new THREE.SphereGeometry(1, 16, 12); g.scale(s[0], s[1], s[2]); return g;
    case "capsule": g = new THREE.CapsuleGeometry(s[0], 2 * s[1], 4, 12); break;
    case "cylinder": g = new THREE.CylinderGeometry(s[0], s[0], 2 * s[1], 24); break;
    case "plane": return new THREE.PlaneGeometry(20, 20);
    default: return null;
  }
  g.rotateX(Math.PI / 2);   // three's capsules and cylinders run along y, MuJoCo's along z
  return g;
}

function setPose(object, a, i) {   // a[i..i+7] = x y z qw qx qy qz
  object.position.set(a[i], a[i + 1], a[i + 2]);
  object.quaternion.set(a[i + 4], a[i + 5], a[i + 6], a[i + 3]);
}

export class World {
  constructor(canvas, doc) {
    this.doc = doc;
    // no antialiasing: with a software GL (SwiftShader, no GPU) it costs more than the scene
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: false });
    this.renderer.setPixelRatio(1);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x2b3038);
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.05, 60);
    this.camera.up.set(0, 0, 1);
    this.controls = new OrbitControls(this.camera, canvas);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x404040, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(1, -2, 4);
    this.scene.add(sun);
    this.bodies = doc.bodies.map(() => { const g = new THREE.Group(); this.scene.add(g); return g; });
    for (const geom of doc.geoms) {
      const geometry = geometryOf(geom);
      if (!geometry) continue;
      const [r, g, b, alpha] = geom.rgba;
      const material = new THREE.MeshLambertMaterial({ color: new THREE.Color(r, g, b), transparent: alpha < 1, opacity: alpha });
      const mesh = new THREE.Mesh(geometry, material);
      setPose(mesh, [...geom.pos, ...geom.quat], 0);
      this.bodies[geom.body].add(mesh);
    }
    this.ball = this.bodies[doc.ball_body];
    this.trailPoints = new Float32Array(TRAIL * 3);
    const trailGeometry = new THREE.BufferGeometry();
    trailGeometry.setAttribute("position", new THREE.BufferAttribute(this.trailPoints, 3));
    this.trail = new THREE.Line(trailGeometry, new THREE.LineBasicMaterial({ color: 0xffe640 }));
    this.trail.frustumCulled = false;
    this.scene.add(this.trail);
    this.paddle = this.makePaddle(doc.paddle);
    const withPrefix = (prefixes) => doc.bodies.map((name, i) => (prefixes.some((p) => name.startsWith(p)) ? i : -1))
      .filter((i) => i >= 0);
    this.opponentBodies = withPrefix(["opp_"]);
    this.playerBodies = withPrefix(["agent_", "opp_"]);
    this.setView("side");
  }

  makePaddle(p) {
    const g = new THREE.CylinderGeometry(p.radius, p.radius, 2 * p.half_thickness, 32);
    g.rotateX(Math.PI / 2);   // the blade's normal is its local z
    const mesh = new THREE.Mesh(g, new THREE.MeshLambertMaterial({ color: 0x2050e0 }));
    mesh.visible = false;
    this.scene.add(mesh);
    return mesh;
  }

  setView(name) {
    const [position, target] = VIEWS[name];
    this.camera.position.set(...position);
    this.controls.target.set(...target);
    this.controls.update();
  }

  // poses: flat array, 7 numbers per body; offset: where this frame starts
  setPoses(poses, offset = 0) {
    for (let b = 0; b < this.bodies.length; b++) setPose(this.bodies[b], poses, offset + 7 * b);
  }

  setTrail(points) {   // points: [[x, y, z], ...] oldest first; the rest collapse onto the newest
    const last = points.length ? points[points.length - 1] : [0, 0, -5];
    for (let i = 0; i < TRAIL; i++) {
      const p = points[Math.max(0, points.length - TRAIL + i)] || last;
      this.trailPoints.set(p, 3 * i);
    }
    this.trail.geometry.attributes.position.needsUpdate = true;
  }

  showOpponent(visible) { for (const i of this.opponentBodies) this.bodies[i].visible = visible; }

  showPlayers(visible) { for (const i of this.playerBodies) this.bodies[i].visible = visible; }

  // A capture's joints or markers: count points, bones as [child, parent] index pairs.
  setMarkers(count, bones, size = 0.04) {
    if (this.markers) { this.scene.remove(this.markers.points, this.markers.lines); }
    this.markers = null;
    if (!count) return;
    const positions = new THREE.BufferAttribute(new Float32Array(3 * count), 3);
    const dots = new THREE.BufferGeometry().setAttribute("position", positions);
    const sticks = new THREE.BufferGeometry().setAttribute("position", positions);   // the same positions
    sticks.setIndex(bones.flat());
    const points = new THREE.Points(dots, new THREE.PointsMaterial({ color: 0x40e0a0, size }));
    const lines = new THREE.LineSegments(sticks, new THREE.LineBasicMaterial({ color: 0x40e0a0 }));
    points.frustumCulled = lines.frustumCulled = false;
    this.scene.add(points, lines);
    this.markers = { points, lines, positions };
  }

  moveMarkers(flat, offset) {
    const m = this.markers;
    m.positions.array.set(flat.subarray ? flat.subarray(offset, offset + m.positions.array.length)
                                        : flat.slice(offset, offset + m.positions.array.length));
    m.positions.needsUpdate = true;
  }

  setPaddle(pos, quat) {   // quat wxyz, or null to keep the last
    this.paddle.visible = true;
    this.paddle.position.set(...pos);
    if (quat) this.paddle.quaternion.set(quat[1], quat[2], quat[3], quat[0]);
  }

  // the ball's position in canvas pixels (tests compare it between screenshots)
  ballOnScreen() {
    const p = this.ball.position.clone().project(this.camera);
    const c = this.renderer.domElement;
    return [(p.x + 1) / 2 * c.clientWidth, (1 - p.y) / 2 * c.clientHeight];
  }

  resize() {
    const c = this.renderer.domElement;
    this.renderer.setSize(c.clientWidth, c.clientHeight, false);
    this.camera.aspect = c.clientWidth / Math.max(1, c.clientHeight);
    this.camera.updateProjectionMatrix();
  }

  render() { this.renderer.render(this.scene, this.camera); }
}
