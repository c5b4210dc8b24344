// uavrl viewer page: draws the state streamed by the viewer server with three.js.
//
// One page for every task: the server's `scene` message carries `scene.task` (the Gymnasium
// id) and the page builds the matching view (urban pursuit, attitude tracking, IoT
// collection, runway landing); frames then go to that view. The core below (socket, keyboard, HUD frame,
// replay controls, render loop) is shared.
//
// Axes: the server speaks world NED metres (x north, y east, z down). three.js is Y-up and
// right-handed, so at this edge a NED vector (n, e, d) becomes three's (e, -d, -n): +x east,
// +y up, -z north. The same proper rotation M maps the body FRD axes of the vehicle models
// (forward -> -z, right -> +x, down -> -y), so a NED quaternion (w, x, y, z) becomes three's
// (x', y', z', w') = (y, -z, -x, w).
// Server-provided text (a recording's header, a frame's fields) reaches the page only through
// textContent (see cell() below), never as HTML; the page's Content-Security-Policy allows no
// inline script either.
import * as THREE from "/vendor/three/three.module.js";

const $ = (id) => document.getElementById(id);
// A HUD value: text, or a list of text and tagged parts ({ cls, text }: drawn as a span of
// that class, its text as text). Classes come from this file only, never from the server.
const tag = (cls, text) => ({ cls, text: String(text) });
// The token of the page's URL (a server off loopback needs it on the socket too).
const TOKEN = new URLSearchParams(location.search).get("token");
const ned = (v) => new THREE.Vector3(v[1], -v[2], -v[0]);
const nedQuat = (q) => new THREE.Quaternion(q[2], -q[3], -q[1], q[0]);
const DEG = 180 / Math.PI;
const URBAN = "uavrl/UrbanPursuit-v0";
const ATTITUDE = "uavrl/AttitudeTracking-v0";
const IOT = "uavrl/IoTCollection-v0";
const RUNWAY = "uavrl/RunwayLanding-v0";

// ------------------------------------------------------------------ keys
// KeyboardEvent.code -> logical key, per task (the server validates the logical names).
const KEYMAPS = {
  [URBAN]: { // forward = north, right = east
    KeyW: "forward", KeyS: "back", KeyA: "left", KeyD: "right",
    ArrowLeft: "left", ArrowRight: "right", ArrowUp: "up", ArrowDown: "down",
  },
  [ATTITUDE]: { // blended into elevator / aileron / rudder
    ArrowUp: "pitch_up", ArrowDown: "pitch_down", ArrowLeft: "roll_left",
    ArrowRight: "roll_right", KeyA: "yaw_left", KeyD: "yaw_right",
  },
  [IOT]: { // blended into the path command (along / across the velocity)
    ArrowUp: "faster", ArrowDown: "slower", ArrowLeft: "left", ArrowRight: "right",
    KeyW: "faster", KeyS: "slower", KeyA: "left", KeyD: "right",
  },
  [RUNWAY]: { // as attitude tracking: elevator / aileron / rudder (the throttle stays the agent's)
    ArrowUp: "pitch_up", ArrowDown: "pitch_down", ArrowLeft: "roll_left",
    ArrowRight: "roll_right", KeyA: "yaw_left", KeyD: "yaw_right",
  },
};
const COMMON_HELP = "P pause · R reset · Esc hand back to the agent · V camera";
const HELP = {
  [URBAN]: "W/S forward/back · A/D or ←/→ left/right · ↑/↓ climb/descend",
  [ATTITUDE]: "↑/↓ pitch up/down · ←/→ roll left/right · A/D yaw left/right (full deflection: tap)",
  [IOT]: "↑/↓ or W/S speed up/slow down · ←/→ or A/D turn left/right (channels stay the agent's)",
  [RUNWAY]: "↑/↓ pitch up/down · ←/→ roll left/right · A/D yaw left/right (throttle stays the agent's; tap)",
};
let MOVE = KEYMAPS[URBAN];

const state = {
  mode: null, hello: null, frames: 0, lastFrame: null, errors: [], latencies: [],
  fpsReceived: 0, renderFps: 0, renders: 0, frameTimes: [], connected: false, scenes: 0,
  task: null,
  view: null, pixelRatio: Math.min(window.devicePixelRatio || 1, 2),
};
window.uavrl = state;

// ------------------------------------------------------------------ renderer
const canvas = $("view");
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false });
// Adaptive resolution: where the page cannot draw every streamed frame (a software renderer,
// no GPU), each render blocks the main thread long enough that key events queue behind it.
// Then the drawing-buffer scale steps down (to at most MIN_PIXEL_RATIO) until renders keep up
// with the stream; with a GPU it stays at the device's ratio.
const MAX_PIXEL_RATIO = Math.min(window.devicePixelRatio || 1, 2);
const MIN_PIXEL_RATIO = 0.4;
renderer.setPixelRatio(MAX_PIXEL_RATIO);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x9ec5e8);
scene.fog = new THREE.Fog(0x9ec5e8, 220, 520);
const camera = new THREE.PerspectiveCamera(60, 1, 0.1, 1000);
scene.add(new THREE.HemisphereLight(0xffffff, 0x445566, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(60, 120, 40);
scene.add(sun);
const world = new THREE.Group();
scene.add(world);

// ------------------------------------------------------------------ shared helpers
function dispose(object) {
  object.traverse((o) => {
    if (o.geometry) o.geometry.dispose();
    if (o.material) [].concat(o.material).forEach((m) => m.dispose());
  });
}

const lambert = (color, extra = {}) => new THREE.MeshLambertMaterial({ color, ...extra });

function makeTrail(parent, color, capacity) {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(capacity * 3), 3));
  geometry.setDrawRange(0, 0);
  const line = new THREE.Line(geometry, new THREE.LineBasicMaterial({ color }));
  line.frustumCulled = false;
  line.userData = { count: 0, capacity };
  parent.add(line);
  return line;
}
function trailClear(trail) {
  trail.userData.count = 0;
  trail.geometry.setDrawRange(0, 0);
}
function trailPush(trail, p) {
  const d = trail.userData;
  const arr = trail.geometry.attributes.position.array;
  if (d.count >= d.capacity) {
    arr.copyWithin(0, 3, d.capacity * 3);
    d.count = d.capacity - 1;
  }
  arr[3 * d.count] = p.x; arr[3 * d.count + 1] = p.y; arr[3 * d.count + 2] = p.z;
  d.count += 1;
  trail.geometry.attributes.position.needsUpdate = true;
  trail.geometry.setDrawRange(0, d.count);
}

// A fixed-wing model in the mapped body axes (forward -z, right +x, up +y), hinge groups for
// the control surfaces: setSurfaces(elevator, aileron, rudder) in rad, Beard & McLain signs
// (positive elevator trailing edge down, positive aileron rolls right, positive rudder yaws
// left).
function makeAircraft(span, chord, colors = {}) {
  const g = new THREE.Group();
  const body = lambert(colors.body ?? 0xdfe3e8);
  const dark = lambert(0x30363d);
  const length = 0.75 * span;
  const fuselage = new THREE.Mesh(
    new THREE.CylinderGeometry(0.045 * span, 0.03 * span, length, 10), body);
  fuselage.rotation.x = Math.PI / 2; // along z
  g.add(fuselage);
  const nose = new THREE.Mesh(new THREE.ConeGeometry(0.045 * span, 0.12 * span, 10),
    lambert(colors.nose ?? 0xff2e63));
  nose.rotation.x = -Math.PI / 2; // points along -z, the body's forward
  nose.position.z = -length / 2 - 0.06 * span;
  g.add(nose);
  const wing = new THREE.Mesh(new THREE.BoxGeometry(span, 0.02 * span, chord), body);
  wing.position.set(0, 0.02 * span, -0.08 * span);
  g.add(wing);
  const surfaces = {};
  const hinge = (name, x, y, z, w, h, d, mat) => {
    const pivot = new THREE.Group();
    pivot.position.set(x, y, z);
    const flap = new THREE.Mesh(new THREE.BoxGeometry(w, h, d), mat);
    flap.position.z = d / 2; // trailing edge behind the hinge (+z)
    pivot.add(flap);
    g.add(pivot);
    surfaces[name] = pivot;
  };
  const te = wing.position.z + chord / 2;
  hinge("aileronRight", 0.32 * span, wing.position.y, te, 0.3 * span, 0.015 * span,
    0.3 * chord, dark);
  hinge("aileronLeft", -0.32 * span, wing.position.y, te, 0.3 * span, 0.015 * span,
    0.3 * chord, dark);
  const tailZ = length / 2 - 0.5 * chord;
  const stab = new THREE.Mesh(new THREE.BoxGeometry(0.36 * span, 0.015 * span, 0.5 * chord), body);
  stab.position.set(0, 0.02 * span, tailZ);
  g.add(stab);
  hinge("elevator", 0, stab.position.y, tailZ + 0.25 * chord, 0.36 * span, 0.012 * span,
    0.3 * chord, dark);
  const fin = new THREE.Mesh(new THREE.BoxGeometry(0.012 * span, 0.16 * span, 0.5 * chord), body);
  fin.position.set(0, 0.1 * span, tailZ);
  g.add(fin);
  hinge("rudder", 0, 0.1 * span, tailZ + 0.25 * chord, 0.01 * span, 0.16 * span,
    0.3 * chord, dark);
  // navigation lights: red left tip, green right tip
  for (const [x, c] of [[-span / 2, 0xff3030], [span / 2, 0x30ff60]]) {
    const light = new THREE.Mesh(new THREE.SphereGeometry(0.025 * span, 8, 6),
      new THREE.MeshBasicMaterial({ color: c }));
    light.position.set(x, wing.position.y, wing.position.z);
    g.add(light);
  }
  g.userData.setSurfaces = (elevator, aileron, rudder) => {
    surfaces.elevator.rotation.x = elevator; // positive: trailing edge down
    surfaces.aileronRight.rotation.x = -aileron; // positive: right up, left down
    surfaces.aileronLeft.rotation.x = aileron;
    surfaces.rudder.rotation.y = -rudder; // positive: trailing edge left
  };
  return g;
}

function makeGrid(size, cell, colorA, colorB, ground) {
  const g = new THREE.Group();
  const plane = new THREE.Mesh(new THREE.PlaneGeometry(size, size), lambert(ground));
  plane.rotation.x = -Math.PI / 2;
  g.add(plane);
  const grid = new THREE.GridHelper(size, Math.round(size / cell), colorA, colorB);
  grid.position.y = 0.05;
  g.add(grid);
  return g;
}

const fmt = (x, n = 1) => (x === null || x === undefined ? "–" : Number(x).toFixed(n));
const deg = (x, n = 1) => (x === null || x === undefined ? "–" : (x * DEG).toFixed(n));
const wrap = (a) => Math.atan2(Math.sin(a), Math.cos(a));

// ------------------------------------------------------------------ view: urban pursuit
function urbanView() {
  const group = new THREE.Group();
  let buildings = new THREE.Group();
  group.add(buildings);
  let ground = null;
  function makeGround(half) {
    const g = makeGrid(2 * half, 10, 0x3c4a33, 0x4a5a40, 0x5b6b4f);
    // North marker: a line from the origin towards -z.
    g.add(new THREE.ArrowHelper(new THREE.Vector3(0, 0, -1), new THREE.Vector3(0, 0.1, 0),
      12, 0xffffff, 3, 2));
    g.userData.half = half;
    return g;
  }
  function setGround(half) {
    if (ground && ground.userData.half === half) return;
    if (ground) { group.remove(ground); dispose(ground); }
    ground = makeGround(half);
    group.add(ground);
  }
  setGround(80);

  function makeDrone() {
    const g = new THREE.Group();
    g.add(new THREE.Mesh(new THREE.BoxGeometry(0.35, 0.15, 0.5), lambert(0x222831)));
    const armMat = lambert(0x393e46);
    const rotorMat = lambert(0x00adb5);
    for (const [x, z] of [[0.3, 0.3], [-0.3, 0.3], [0.3, -0.3], [-0.3, -0.3]]) {
      const arm = new THREE.Mesh(new THREE.BoxGeometry(0.05, 0.04, 0.6), armMat);
      arm.position.set(x / 2, 0, z / 2);
      arm.lookAt(new THREE.Vector3(x, 0, z));
      g.add(arm);
      const rotor = new THREE.Mesh(new THREE.CylinderGeometry(0.14, 0.14, 0.02, 16), rotorMat);
      rotor.position.set(x, 0.06, z);
      g.add(rotor);
    }
    const nose = new THREE.Mesh(new THREE.ConeGeometry(0.08, 0.25, 8), lambert(0xff2e63));
    nose.rotation.x = -Math.PI / 2; // points along -z, the body's forward
    nose.position.set(0, 0, -0.35);
    g.add(nose);
    g.scale.setScalar(2.0); // visible from the chase camera
    return g;
  }
  const drone = makeDrone();
  group.add(drone);
  const target = new THREE.Mesh(new THREE.BoxGeometry(2.2, 2.0, 4.0), lambert(0xe23e57));
  group.add(target);
  const droneTrail = makeTrail(group, 0x00e5ff, 4000);
  const targetTrail = makeTrail(group, 0xffa500, 4000);

  let rays = null;
  function makeRays(count) {
    if (rays) { group.remove(rays); dispose(rays); }
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(count * 6), 3));
    geometry.setAttribute("color", new THREE.BufferAttribute(new Float32Array(count * 6), 3));
    rays = new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ vertexColors: true }));
    rays.frustumCulled = false;
    group.add(rays);
  }
  // Hit distance -> colour: red when close, yellow halfway, green at the ray's range.
  const rayColor = new THREE.Color();
  function colorFor(fraction, kind) {
    if (kind === 0) return rayColor.setRGB(0.35, 0.55, 0.35); // nothing within range
    const f = Math.max(0, Math.min(1, fraction));
    return f < 0.5 ? rayColor.setRGB(1, 2 * f, 0) : rayColor.setRGB(2 * (1 - f), 1, 0);
  }

  return {
    task: URBAN, group, good: "success", chase: true, fog: [220, 520], far: 1000,
    overview: [new THREE.Vector3(0, 150, 110), new THREE.Vector3(0, 0, 0)],
    setScene(sc) {
      group.remove(buildings);
      dispose(buildings);
      buildings = new THREE.Group();
      const normal = lambert(0xb8b5ad);
      const corridor = lambert(0x8d99ae);
      for (const b of sc.buildings) {
        const lo = b.min, hi = b.max;
        const size = [hi[1] - lo[1], hi[2] - lo[2], hi[0] - lo[0]];
        const mesh = new THREE.Mesh(new THREE.BoxGeometry(...size), b.corridor ? corridor : normal);
        mesh.position.copy(ned([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2]));
        buildings.add(mesh);
      }
      group.add(buildings);
      if (sc.arena_half_size) setGround(sc.arena_half_size);
      trailClear(droneTrail);
      trailClear(targetTrail);
    },
    setFrame(f, { moved, restart }) {
      const p = ned(f.drone_position);
      drone.position.copy(p);
      drone.quaternion.copy(nedQuat(f.drone_quaternion));
      target.position.copy(ned(f.target_position));
      if (restart) { trailClear(droneTrail); trailClear(targetTrail); }
      if (moved) { trailPush(droneTrail, p); trailPush(targetTrail, target.position); }
      const dirs = state.hello ? state.hello.ray_directions : null;
      if (!dirs) return;
      if (!rays || rays.geometry.attributes.position.count !== dirs.length * 2) makeRays(dirs.length);
      const pos = rays.geometry.attributes.position.array;
      const col = rays.geometry.attributes.color.array;
      const range = state.hello.ray_max_range || 20;
      dirs.forEach((d, i) => {
        const dist = f.ray_distance[i] ?? range;
        const end = ned([
          f.drone_position[0] + d[0] * dist, f.drone_position[1] + d[1] * dist,
          f.drone_position[2] + d[2] * dist,
        ]);
        pos.set([p.x, p.y, p.z, end.x, end.y, end.z], 6 * i);
        const c = colorFor(dist / range, f.ray_kind[i]);
        col.set([c.r, c.g, c.b, c.r, c.g, c.b], 6 * i);
      });
      rays.geometry.attributes.position.needsUpdate = true;
      rays.geometry.attributes.color.needsUpdate = true;
    },
    hud(f) {
      const cv = f.command_velocity || [0, 0, 0];
      return [
        ["speed", `${fmt(f.speed)} m/s`],
        ["distance to target", `${fmt(f.distance)} m`],
        ["altitude", `${fmt(-f.drone_position[2])} m`],
        ["command N/E/D", `${fmt(cv[0])} ${fmt(cv[1])} ${fmt(cv[2])} m/s`],
      ];
    },
    camera(chase, camGoal, lookGoal) {
      // Behind the drone (south of it: its heading is held north) and above, looking north.
      camGoal.copy(drone.position).add(new THREE.Vector3(0, 6, 14));
      lookGoal.copy(drone.position).add(new THREE.Vector3(0, -1, -12));
    },
  };
}

// ------------------------------------------------------------------ view: attitude tracking
function attitudeView() {
  const group = new THREE.Group();
  let ground = null;
  let aircraft = null;
  let scale = 1.5;
  const trail = makeTrail(group, 0x00e5ff, 6000);
  // The commanded attitude: where the nose should point (pitch and yaw references).
  const commandArrow = new THREE.ArrowHelper(new THREE.Vector3(0, 0, -1), new THREE.Vector3(),
    14, 0xffd33d, 2.5, 1.2);
  group.add(commandArrow);
  const forward = new THREE.Vector3();
  const adi = $("adi");

  function drawAdi(f) {
    const ctx = adi.getContext("2d");
    const w = adi.width, h = adi.height;
    const [roll, pitch] = f.attitude;
    const ppd = 3; // pixels per degree of pitch
    ctx.save();
    ctx.clearRect(0, 0, w, h);
    ctx.beginPath();
    ctx.arc(w / 2, h / 2, w / 2, 0, 2 * Math.PI);
    ctx.clip();
    ctx.translate(w / 2, h / 2);
    ctx.rotate(-roll);
    ctx.translate(0, pitch * DEG * ppd);
    ctx.fillStyle = "#3b82c4";
    ctx.fillRect(-2 * w, -4 * h, 4 * w, 4 * h);
    ctx.fillStyle = "#8b5a2b";
    ctx.fillRect(-2 * w, 0, 4 * w, 4 * h);
    ctx.strokeStyle = "#fff";
    ctx.fillStyle = "#fff";
    ctx.font = "9px sans-serif";
    ctx.lineWidth = 1;
    for (let d = -30; d <= 30; d += 5) {
      const y = -d * ppd;
      const half = d === 0 ? w : d % 10 === 0 ? 22 : 10;
      ctx.beginPath(); ctx.moveTo(-half, y); ctx.lineTo(half, y); ctx.stroke();
      if (d !== 0 && d % 10 === 0) ctx.fillText(String(d), 25, y + 3);
    }
    // pitch command bug (yellow): where the pitch reference sits on the ladder
    const yc = -(f.pitch_command ?? 0) * DEG * ppd;
    ctx.strokeStyle = "#ffd33d";
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(-30, yc); ctx.lineTo(30, yc); ctx.stroke();
    ctx.restore();
    // fixed aircraft symbol
    ctx.save();
    ctx.translate(w / 2, h / 2);
    ctx.strokeStyle = "#ff9f1c";
    ctx.lineWidth = 3;
    ctx.beginPath();
    ctx.moveTo(-34, 0); ctx.lineTo(-12, 0); ctx.lineTo(-6, 6); ctx.moveTo(34, 0); ctx.lineTo(12, 0);
    ctx.lineTo(6, 6);
    ctx.stroke();
    ctx.fillStyle = "#ff9f1c";
    ctx.fillRect(-2, -2, 4, 4);
    // heading vs command, bottom
    ctx.fillStyle = "rgba(13,17,23,0.75)";
    ctx.fillRect(-44, h / 2 - 26, 88, 16);
    ctx.fillStyle = "#e6edf3";
    ctx.font = "11px ui-monospace, monospace";
    ctx.textAlign = "center";
    const hdg = ((f.attitude[2] * DEG) + 360) % 360;
    const cmd = (((f.yaw_command ?? 0) * DEG) + 360) % 360;
    ctx.fillText(`${hdg.toFixed(0)}° → ${cmd.toFixed(0)}°`, 0, h / 2 - 14);
    ctx.restore();
  }

  return {
    task: ATTITUDE, group, good: "completed", chase: true, fog: [800, 4000], far: 8000,
    overview: null,
    onShow() { adi.style.display = "block"; },
    onHide() { adi.style.display = "none"; },
    setScene(sc) {
      if (aircraft) { group.remove(aircraft); dispose(aircraft); }
      scale = Math.max(1, 4.5 / (sc.span || 3));
      aircraft = makeAircraft(sc.span || 3, sc.chord || 0.47);
      aircraft.scale.setScalar(scale); // visible from the chase camera
      group.add(aircraft);
      if (ground) { group.remove(ground); dispose(ground); }
      ground = makeGrid(8000, 50, 0x3c4a33, 0x4a5a40, 0x5b6b4f);
      const start = ned(sc.start_position || [0, 0, 0]);
      ground.position.set(Math.round(start.x / 50) * 50, 0, Math.round(start.z / 50) * 50);
      group.add(ground);
      trailClear(trail);
    },
    setFrame(f, { moved, restart }) {
      if (!aircraft) return;
      const p = ned(f.position);
      aircraft.position.copy(p);
      aircraft.quaternion.copy(nedQuat(f.quaternion));
      const a = f.actuators || [0, 0, 0, 0];
      aircraft.userData.setSurfaces(a[0], a[1], a[2]);
      const tc = f.pitch_command ?? 0, pc = f.yaw_command ?? 0;
      commandArrow.position.copy(p);
      commandArrow.setDirection(ned([Math.cos(tc) * Math.cos(pc), Math.cos(tc) * Math.sin(pc),
        -Math.sin(tc)]).normalize());
      if (restart) trailClear(trail);
      if (moved) trailPush(trail, p);
      drawAdi(f);
    },
    hud(f) {
      const [roll, pitch, yaw] = f.attitude;
      const h = state.hello || {};
      const a = f.actuators || [0, 0, 0, 0];
      const ref = state.sceneData ? state.sceneData.airspeed_reference : null;
      const ePitch = (f.pitch_command ?? 0) - pitch;
      const eYaw = wrap((f.yaw_command ?? 0) - yaw);
      const env = f.violation ? tag("warn", "outside") : tag("ok", "inside");
      return [
        ["aircraft", `${h.aircraft || "?"} · ${f.change || h.change || ""}`],
        ["airspeed", `${fmt(f.airspeed)} m/s (ref ${fmt(ref)})`],
        ["altitude", `${fmt(f.altitude)} m`],
        ["pitch / cmd", `${deg(pitch)}° / ${deg(f.pitch_command)}° (err ${deg(ePitch)})`],
        ["yaw / cmd", `${deg(yaw)}° / ${deg(f.yaw_command)}° (err ${deg(eYaw)})`],
        ["roll", `${deg(roll)}°`],
        ["alpha / beta", `${deg(f.alpha)}° / ${deg(f.beta)}°`],
        ["elev / ail / rud", `${deg(a[0])} ${deg(a[1])} ${deg(a[2])}°`],
        ["throttle", `${fmt(100 * a[3], 0)} %`],
        ["envelope", [env, ` · ${f.violations ?? 0} steps`]],
      ];
    },
    camera(chase, camGoal, lookGoal) {
      if (!aircraft) return;
      const yaw = state.lastFrame ? state.lastFrame.attitude[2] : 0;
      forward.copy(ned([Math.cos(yaw), Math.sin(yaw), 0]));
      if (chase) { // behind along the heading (not the roll), a little above
        camGoal.copy(aircraft.position).addScaledVector(forward, -6 * scale).add(
          new THREE.Vector3(0, 2 * scale, 0));
        lookGoal.copy(aircraft.position).addScaledVector(forward, 6 * scale);
      } else { // side view from the right of the heading
        camGoal.copy(aircraft.position).add(new THREE.Vector3(-forward.z, 0, forward.x)
          .multiplyScalar(14 * scale)).add(new THREE.Vector3(0, 3 * scale, 0));
        lookGoal.copy(aircraft.position);
      }
    },
  };
}

// ------------------------------------------------------------------ view: IoT collection
function iotView() {
  const group = new THREE.Group();
  let region = new THREE.Group();
  group.add(region);
  let devices = [];
  let size = 1000;
  let altitude = 100;
  const uav = makeAircraft(3, 0.47, { body: 0xf0f6fc });
  uav.scale.setScalar(14); // about 42 m span: visible over the 1 km region
  group.add(uav);
  const trail = makeTrail(group, 0x00e5ff, 2000);
  const channelColors = [0xffd33d, 0xff7b72, 0xa371f7, 0x79c0ff, 0x56d364, 0xf778ba];
  const maxLinks = 16;
  const linkGeometry = new THREE.BufferGeometry();
  linkGeometry.setAttribute("position",
    new THREE.BufferAttribute(new Float32Array(maxLinks * 6), 3));
  linkGeometry.setAttribute("color", new THREE.BufferAttribute(new Float32Array(maxLinks * 6), 3));
  const links = new THREE.LineSegments(linkGeometry,
    new THREE.LineBasicMaterial({ vertexColors: true }));
  links.frustumCulled = false;
  group.add(links);
  let rangeRing = null;
  const full = new THREE.Color(0xf0883e), empty = new THREE.Color(0x6e7681);
  const forward = new THREE.Vector3();
  const box = 30; // device box side (m)

  return {
    task: IOT, group, good: "reached_destination", chase: false, fog: [2500, 6000], far: 9000,
    overview: null,
    setScene(sc) {
      size = sc.region_size || 1000;
      altitude = sc.altitude || 100;
      group.remove(region);
      dispose(region);
      region = new THREE.Group();
      const centre = ned([size / 2, size / 2, 0]);
      const outside = new THREE.Mesh(new THREE.PlaneGeometry(3 * size, 3 * size), lambert(0x4a5a40));
      outside.rotation.x = -Math.PI / 2;
      outside.position.set(centre.x, -0.5, centre.z);
      region.add(outside);
      const inside = makeGrid(size, 100, 0x3c4a33, 0x55684a, 0x6b7d5c);
      inside.position.set(centre.x, 0, centre.z);
      region.add(inside);
      // start (green pad) and destination (blue ring of the arrival radius, and a pole)
      const start = new THREE.Mesh(new THREE.CylinderGeometry(18, 18, 3, 24), lambert(0x2ea043));
      start.position.copy(ned([sc.start[0], sc.start[1], -1.5]));
      region.add(start);
      const r = sc.destination_radius || 100;
      const ring = new THREE.Mesh(new THREE.RingGeometry(0.85 * r, r, 48),
        new THREE.MeshBasicMaterial({ color: 0x388bfd, side: THREE.DoubleSide }));
      ring.rotation.x = -Math.PI / 2;
      ring.position.copy(ned([sc.destination[0], sc.destination[1], -0.5]));
      region.add(ring);
      const pole = new THREE.Mesh(new THREE.CylinderGeometry(3, 3, altitude, 8), lambert(0x388bfd));
      pole.position.copy(ned([sc.destination[0], sc.destination[1], -altitude / 2]));
      region.add(pole);
      // the link range on the ground under the UAV (3-D range at this altitude)
      const link = sc.max_link_distance || 250;
      const radius = Math.sqrt(Math.max(link * link - altitude * altitude, 1));
      rangeRing = new THREE.Mesh(new THREE.RingGeometry(radius - 3, radius, 64),
        new THREE.MeshBasicMaterial({ color: 0xffffff, transparent: true, opacity: 0.45,
          side: THREE.DoubleSide }));
      rangeRing.rotation.x = -Math.PI / 2;
      region.add(rangeRing);
      devices = sc.devices.map((d) => {
        const mesh = new THREE.Mesh(new THREE.BoxGeometry(box, box, box), lambert(full.getHex()));
        mesh.position.copy(ned([d[0], d[1], -box / 2]));
        region.add(mesh);
        return mesh;
      });
      group.add(region);
      trailClear(trail);
    },
    setFrame(f, { moved, restart }) {
      const p = ned(f.uav_position);
      uav.position.copy(p);
      const v = f.uav_velocity || [1, 0];
      const yaw = Math.atan2(v[1], v[0]);
      uav.quaternion.copy(nedQuat([Math.cos(yaw / 2), 0, 0, Math.sin(yaw / 2)]));
      if (rangeRing) rangeRing.position.set(p.x, 0.3, p.z);
      (f.remaining_fraction || []).forEach((frac, i) => {
        const mesh = devices[i];
        if (!mesh) return;
        const x = Math.max(0, Math.min(1, frac ?? 0));
        mesh.material.color.copy(empty).lerp(full, x); // full (orange) -> empty (grey)
        mesh.scale.y = 0.25 + 0.75 * x; // and lower as it empties
        mesh.position.y = (box * mesh.scale.y) / 2;
      });
      const pos = linkGeometry.attributes.position.array;
      const col = linkGeometry.attributes.color.array;
      let n = 0;
      (f.allocation || []).forEach((device, k) => {
        if (device < 0 || !devices[device] || n >= maxLinks) return;
        const d = devices[device].position;
        const c = new THREE.Color(channelColors[k % channelColors.length]);
        pos.set([p.x, p.y, p.z, d.x, d.y + (box * devices[device].scale.y) / 2, d.z], 6 * n);
        col.set([c.r, c.g, c.b, c.r, c.g, c.b], 6 * n);
        n += 1;
      });
      linkGeometry.setDrawRange(0, 2 * n);
      linkGeometry.attributes.position.needsUpdate = true;
      linkGeometry.attributes.color.needsUpdate = true;
      if (restart) trailClear(trail);
      if (moved) trailPush(trail, p);
    },
    hud(f) {
      const h = state.hello || {};
      const e0 = h.initial_energy || 1;
      const low = h.energy_reserve !== undefined && f.energy_j < h.energy_reserve;
      const energy = `${fmt(f.energy_j, 0)} J (${fmt((100 * f.energy_j) / e0, 0)} %)`;
      const done = (f.remaining_fraction || []).filter((x) => x === 0).length;
      const served = (f.allocation || []).map((d, k) => (d < 0 ? `${k}:–` : `${k}:${d}`)).join(" ");
      const acc = f.path_acceleration || [0, 0];
      return [
        ["layout", `${(state.sceneData && state.sceneData.layout) || h.layout || "?"}`],
        ["flight time", `${fmt(f.flight_time, 0)} / ${fmt(h.max_flight_time, 0)} s`],
        ["energy", low ? [tag("warn", energy)] : energy],
        ["data collected", `${fmt(100 * (f.data_fraction || 0))} %`],
        ["devices emptied", `${done} / ${(f.remaining_fraction || []).length}`],
        ["speed", `${fmt(f.speed)} m/s`],
        ["channels (dev)", served || "–"],
        ["accel along/right", `${fmt(acc[0])} ${fmt(acc[1])} m/s²`],
      ];
    },
    camera(chase, camGoal, lookGoal) {
      if (chase) {
        const v = state.lastFrame ? state.lastFrame.uav_velocity : [1, 0];
        const yaw = Math.atan2(v[1], v[0]);
        forward.copy(ned([Math.cos(yaw), Math.sin(yaw), 0]));
        camGoal.copy(uav.position).addScaledVector(forward, -220).add(new THREE.Vector3(0, 140, 0));
        lookGoal.copy(uav.position).addScaledVector(forward, 120);
        lookGoal.y = 0;
      } else { // the whole region from the south, high up, a little right of the HUD
        camGoal.copy(ned([-0.3 * size, 0.38 * size, -1.05 * size]));
        lookGoal.copy(ned([0.5 * size, 0.38 * size, 0]));
      }
    },
  };
}

// ------------------------------------------------------------------ view: runway landing
// The runway in the scene's runway frame (s along from the threshold, l right of the
// centreline, m) -> three.js, at height y. The markings follow the camera's layout
// (uavrl.sensors.camera.RunwayWorld, mirrored at the far end), so the page and the inset show
// the same runway.
function runwayRects(rw) {
  const L = rw.length, half = rw.width / 2, m = rw.markings;
  const rects = []; // [s0, s1, l0, l1]
  if (!m) return rects;
  const both = (s0, s1, l0, l1) => { // both ends (the far end is the opposite threshold)
    rects.push([s0, s1, l0, l1], [L - s1, L - s0, l0, l1]);
  };
  const sides = (s0, s1, a, b) => { both(s0, s1, a, b); both(s0, s1, -b, -a); };
  const e = m.edge_line_width;
  rects.push([0, L, half - e, half], [0, L, -half, -half + e]);
  const cw = m.centreline_width / 2;
  for (let s = m.dash_start; s < L / 2; s += m.dash_length + m.dash_gap) {
    both(s, Math.min(s + m.dash_length, L / 2), -cw, cw);
  }
  if (m.mark_spacing === undefined) return rects;
  // the lateral bar pattern: bars of bar_width, gaps of bar_width, a gap on the centreline
  const bars = [];
  const barMax = half - m.bar_margin;
  for (let a = m.bar_width / 2; a < barMax; a += 2 * m.bar_width) {
    bars.push([a, Math.min(a + m.bar_width, barMax)]);
  }
  const band = [m.aim_offset, m.aim_offset + m.aim_width];
  for (let n = 0; ; n += 1) { // groups of transverse marks
    const s0 = m.mark_start + n * m.mark_spacing;
    if (s0 >= L / 2) break;
    const s1 = Math.min(s0 + m.mark_length, L / 2);
    if (n === 0) bars.forEach(([a, b]) => sides(s0, s1, a, b)); // threshold bars
    else if (n === m.aim_group) sides(s0, s1, band[0], band[1]); // aiming point
    else { // touchdown zone: the bars inside the band
      bars.forEach(([a, b]) => {
        const lo = Math.max(a, band[0]), hi = Math.min(b, band[1]);
        if (hi > lo) sides(s0, s1, lo, hi);
      });
    }
  }
  return rects;
}

function runwayView() {
  const group = new THREE.Group();
  let ground = null, runway = null, aircraft = null;
  let scale = 1.5;
  let rw = { threshold: [0, 0], heading: 0, length: 1000, width: 30 };
  const trail = makeTrail(group, 0x00e5ff, 4000);
  const lastTrail = makeTrail(group, 0x8b949e, 4000); // the previous episode's approach
  const forward = new THREE.Vector3();
  // Where on the ground the last episode touched down (green: a landing, red: a crash).
  const touchdown = new THREE.Mesh(new THREE.RingGeometry(1.2, 2.2, 24),
    new THREE.MeshBasicMaterial({ color: 0x3fb950, side: THREE.DoubleSide, depthTest: false,
      depthWrite: false }));
  touchdown.rotation.x = -Math.PI / 2;
  touchdown.renderOrder = -0.5;
  touchdown.visible = false;
  group.add(touchdown);
  // Dead reckoning between the 10 Hz frames: the aircraft glides on along its velocity.
  let pose = null;

  // runway frame -> NED -> three
  const toNed = (s, l, h = 0) => {
    const c = Math.cos(rw.heading), sn = Math.sin(rw.heading);
    return [rw.threshold[0] + s * c - l * sn, rw.threshold[1] + s * sn + l * c, -h];
  };
  const at = (s, l, h = 0) => ned(toNed(s, l, h));

  function quads(rects, y) {
    const pos = [];
    for (const [s0, s1, l0, l1] of rects) {
      const a = at(s0, l0), b = at(s1, l0), c = at(s1, l1), d = at(s0, l1);
      // counter-clockwise seen from above (+y), whatever the heading
      const up = new THREE.Vector3().subVectors(b, a).cross(new THREE.Vector3().subVectors(c, a)).y;
      const tri = up > 0 ? [a, b, c, a, c, d] : [a, c, b, a, d, c];
      for (const v of tri) pos.push(v.x, y, v.z);
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(new Float32Array(pos), 3));
    g.computeVertexNormals();
    return g;
  }
  // Ground, asphalt and markings are coplanar: drawn in this order, without depth test (only
  // the ground lies behind them), so they never z-fight at a kilometre.
  const flat = (mesh, order) => {
    mesh.renderOrder = order;
    [].concat(mesh.material).forEach((mat) => { mat.depthTest = false; mat.depthWrite = false; });
    return mesh;
  };

  function build(sc) {
    if (runway) { group.remove(runway); dispose(runway); }
    if (ground) { group.remove(ground); dispose(ground); }
    runway = new THREE.Group();
    const L = rw.length, half = rw.width / 2;
    runway.add(flat(new THREE.Mesh(quads([[0, L, -half, half]], 0.05),
      new THREE.MeshBasicMaterial({ color: 0x34383d })), -2));
    runway.add(flat(new THREE.Mesh(quads(runwayRects(rw), 0.08),
      new THREE.MeshBasicMaterial({ color: 0xe8eaec })), -1));
    // the glide path: from the aim point back along the approach
    const gs = sc.glide_slope ?? 0.061, aim = sc.aim_distance ?? 300;
    const back = -(sc.limits ? sc.limits.max_behind : 1500);
    const path = new THREE.BufferGeometry().setFromPoints([
      at(aim, 0, 0.1), at(back, 0, Math.tan(gs) * (aim - back))]);
    runway.add(new THREE.Line(path, new THREE.LineBasicMaterial({ color: 0xffd33d,
      transparent: true, opacity: 0.55 })));
    // the extended centreline on the grass before the threshold
    const ext = [];
    for (let s = -30; s > back; s -= 60) ext.push([s - 30, s, -0.45, 0.45]);
    runway.add(flat(new THREE.Mesh(quads(ext, 0.05),
      new THREE.MeshBasicMaterial({ color: 0xa9b1ba, transparent: true, opacity: 0.5 })), -1.5));
    group.add(runway);
    ground = makeGrid(8000, 50, 0x3c4a33, 0x4a5a40, 0x5b6b4f);
    ground.children.forEach((c, i) => flat(c, i === 0 ? -4 : -3));
    const mid = at(L / 2, 0);
    ground.position.set(Math.round(mid.x / 50) * 50, 0, Math.round(mid.z / 50) * 50);
    group.add(ground);
  }

  // The onboard camera's image: an H x W grey canvas, drawn a few times its size with
  // nearest-neighbour scaling (CSS image-rendering: pixelated), bottom right.
  const box = document.createElement("div");
  box.id = "camera-box";
  Object.assign(box.style, {
    position: "absolute", right: "10px", bottom: "52px", display: "none", padding: "4px",
    background: "rgba(13,17,23,0.78)", borderRadius: "6px", pointerEvents: "none",
    color: "#8b949e", font: "11px ui-monospace, monospace", textAlign: "center",
  });
  const inset = document.createElement("canvas");
  inset.id = "camera";
  inset.setAttribute("aria-label", "onboard camera image");
  Object.assign(inset.style, { display: "block", imageRendering: "pixelated" });
  const caption = document.createElement("div");
  box.append(inset, caption);
  document.body.appendChild(box);
  const insetCtx = inset.getContext("2d");
  let image = null;
  state.inset = { draws: 0, width: 0, height: 0 };

  function drawInset(b64) {
    const cam = (state.sceneData && state.sceneData.camera) || { width: 64, height: 64 };
    const w = cam.width, h = cam.height;
    const bytes = atob(b64);
    if (bytes.length !== w * h) return;
    if (inset.width !== w || inset.height !== h || !image) {
      inset.width = w;
      inset.height = h;
      const k = Math.max(1, Math.floor(200 / Math.max(w, h)));
      inset.style.width = `${k * w}px`;
      inset.style.height = `${k * h}px`;
      caption.textContent = `onboard camera ${w}×${h} (×${k})`;
      image = insetCtx.createImageData(w, h);
    }
    const px = image.data;
    for (let i = 0; i < w * h; i += 1) {
      const v = bytes.charCodeAt(i);
      px[4 * i] = v; px[4 * i + 1] = v; px[4 * i + 2] = v; px[4 * i + 3] = 255;
    }
    insetCtx.putImageData(image, 0, 0);
    state.inset = { draws: state.inset.draws + 1, width: w, height: h };
  }

  return {
    task: RUNWAY, group, good: "success", chase: true, fog: [1500, 7000], far: 9000,
    overview: null,
    onShow() { box.style.display = "block"; },
    onHide() { box.remove(); },
    setScene(sc) {
      rw = sc.runway || rw;
      build(sc);
      if (aircraft) { group.remove(aircraft); dispose(aircraft); }
      scale = Math.max(1, 4.5 / (sc.span || 3));
      aircraft = makeAircraft(sc.span || 3, sc.chord || 0.2);
      aircraft.scale.setScalar(scale); // visible from the chase camera
      group.add(aircraft);
      if (trail.userData.count > 1) { // keep the approach that just ended, in grey
        lastTrail.geometry.attributes.position.array.set(trail.geometry.attributes.position.array);
        lastTrail.userData.count = trail.userData.count;
        lastTrail.geometry.attributes.position.needsUpdate = true;
        lastTrail.geometry.setDrawRange(0, trail.userData.count);
      }
      trailClear(trail);
      pose = null;
    },
    setFrame(f, { moved, restart }) {
      if (!aircraft) return;
      const p = ned(f.position);
      aircraft.position.copy(p);
      aircraft.quaternion.copy(nedQuat(f.quaternion));
      const a = f.actuators || [0, 0, 0, 0];
      aircraft.userData.setSurfaces(a[0], a[1], a[2]);
      pose = { p, v: ned(f.velocity || [0, 0, 0]), t: performance.now(),
        live: moved && !restart && !f.paused };
      if (restart) trailClear(trail);
      if (moved) trailPush(trail, p);
      const td = f.last_touchdown;
      touchdown.visible = !!td;
      if (td) {
        touchdown.position.copy(at(td.x, td.y)).setY(0.1);
        touchdown.material.color.set(td.success ? 0x3fb950 : 0xf85149);
      }
      if (f.camera) drawInset(f.camera);
    },
    tick(now) { // between frames: on along the velocity, for at most 1.5 frame periods
      if (!pose || !pose.live || !aircraft) return false;
      const period = 1000 / ((state.hello && state.hello.rate_hz) || 10);
      const dt = Math.min(now - pose.t, 1.5 * period);
      aircraft.position.copy(pose.p).addScaledVector(pose.v, dt / 1000);
      return now - pose.t < 1.5 * period;
    },
    hud(f) {
      const h = state.hello || {};
      const sc = state.sceneData || {};
      const lim = sc.limits || {};
      const [roll, pitch] = f.attitude || [0, 0, 0];
      const [x, y] = f.runway_position || [0, 0];
      const a = f.actuators || [0, 0, 0, 0];
      const side = y > 0.05 ? "right" : y < -0.05 ? "left" : "";
      const sink = `${fmt(f.sink_rate)} m/s`;
      const hot = lim.sink !== undefined && f.sink_rate > lim.sink && f.gear_height < 10;
      const env = f.violation ? tag("warn", "outside") : tag("ok", "inside");
      const td = f.last_touchdown;
      const tdText = td ? [tag(td.success ? "ok" : "warn", td.success ? "✓" : "✗"),
        ` y ${fmt(td.y)} m · sink ${fmt(td.sink_rate)} · hdg ${fmt(td.heading_error_deg)}° · ` +
        `${fmt(td.x, 0)} m`] : "–";
      return [
        ["aircraft", `${h.aircraft || sc.aircraft || "?"} · case ${f.case ?? sc.case ?? "?"}`],
        ["height (gear)", `${fmt(f.gear_height)} m`],
        ["airspeed", `${fmt(f.airspeed)} m/s`],
        ["sink rate", hot ? [tag("warn", sink)] : sink],
        ["lateral offset", `${fmt(Math.abs(y))} m ${side}`],
        ["glide path dev", `${f.glide_deviation > 0 ? "+" : ""}${fmt(f.glide_deviation)} m`],
        ["to threshold", x < 0 ? `${fmt(-x, 0)} m` : `${fmt(x, 0)} m past`],
        ["heading error", `${deg(f.heading_error)}°`],
        ["pitch / roll", `${deg(pitch)}° / ${deg(roll)}°`],
        ["elev / ail / rud", `${deg(a[0])} ${deg(a[1])} ${deg(a[2])}°`],
        ["throttle", `${fmt(100 * a[3], 0)} %`],
        ["envelope", [env, ` · ${f.violations ?? 0} steps`]],
        ["last touchdown", tdText],
      ];
    },
    camera(chase, camGoal, lookGoal) {
      if (!aircraft) return;
      const yaw = state.lastFrame && state.lastFrame.attitude ? state.lastFrame.attitude[2] : 0;
      forward.copy(ned([Math.cos(yaw), Math.sin(yaw), 0]));
      if (chase) { // behind along the heading (not the roll), a little above
        camGoal.copy(aircraft.position).addScaledVector(forward, -9 * scale).add(
          new THREE.Vector3(0, 2.5 * scale, 0));
        lookGoal.copy(aircraft.position).addScaledVector(forward, 12 * scale);
      } else { // from the left of the heading: the attitude, the sink and the runway ahead
        camGoal.copy(aircraft.position).add(new THREE.Vector3(forward.z, 0, -forward.x)
          .multiplyScalar(16 * scale)).addScaledVector(forward, -4 * scale)
          .add(new THREE.Vector3(0, 2 * scale, 0));
        lookGoal.copy(aircraft.position).addScaledVector(forward, 4 * scale);
      }
    },
  };
}

// A task this page cannot draw: say so, draw a grid, keep the HUD and the controls.
function unknownView(task) {
  const group = new THREE.Group();
  group.add(makeGrid(200, 10, 0x3c4a33, 0x4a5a40, 0x5b6b4f));
  return {
    task, group, good: null, chase: false, fog: [220, 520], far: 1000, overview: null,
    setScene() {}, setFrame() {},
    hud() { return [["task", `${task} (not drawn by this page)`]]; },
    camera(chase, camGoal, lookGoal) { camGoal.set(0, 60, 90); lookGoal.set(0, 0, 0); },
  };
}

const VIEWS = {
  [URBAN]: urbanView, [ATTITUDE]: attitudeView, [IOT]: iotView, [RUNWAY]: runwayView,
};
let view = null;
let chase = true;

function showView(task) {
  if (view && view.task === task) return;
  if (view) {
    world.remove(view.group);
    dispose(view.group);
    if (view.onHide) view.onHide();
  }
  view = (VIEWS[task] || (() => unknownView(task)))();
  world.add(view.group);
  if (view.onShow) view.onShow();
  chase = view.chase;
  scene.fog.near = view.fog[0];
  scene.fog.far = view.fog[1];
  camera.far = view.far;
  camera.updateProjectionMatrix();
  lastStep = null;
  state.view = task in VIEWS ? task : "unknown";
}

// ------------------------------------------------------------------ scene and frames
function setScene(msg) {
  dirty = true;
  state.scenes += 1;
  const task = msg.scene.task || (state.hello && state.hello.task) || URBAN;
  state.task = task;
  state.sceneData = msg.scene;
  showView(task);
  view.setScene(msg.scene);
}

let lastStep = null;
function setFrame(f) {
  if (!view) return; // the greeting always sends a scene first
  dirty = true;
  state.frames += 1;
  state.lastFrame = f;
  const now = performance.now();
  state.frameTimes.push(now);
  while (state.frameTimes.length && now - state.frameTimes[0] > 1000) state.frameTimes.shift();
  state.fpsReceived = state.frameTimes.length;

  const moved = lastStep === null || f.step !== lastStep.step || f.episode !== lastStep.episode;
  const restart = lastStep !== null && (f.episode !== lastStep.episode || f.step < lastStep.step);
  view.setFrame(f, { moved, restart });
  lastStep = { step: f.step, episode: f.episode };

  // Key-to-effect latency: the first frame whose applied input seq reaches a pending press.
  if (typeof f.input_seq === "number") {
    for (const [seq, t0] of pending) {
      if (seq <= f.input_seq) {
        state.latencies.push(now - t0);
        pending.delete(seq);
      }
    }
  }
  updateHud(f);
  if (state.mode === "replay" && f.replay) updateReplay(f.replay);
}

// One HUD cell as DOM: a span whose text parts are text nodes (never parsed as HTML).
function cell(value, cls, label) {
  const span = document.createElement("span");
  if (cls) {
    span.className = cls;
    span.textContent = String(label);
    return span;
  }
  for (const part of Array.isArray(value) ? value : [value]) {
    if (part && typeof part === "object") {
      const inner = document.createElement("span");
      inner.className = part.cls;
      inner.textContent = part.text;
      span.append(inner);
    } else {
      span.append(String(part ?? ""));
    }
  }
  return span;
}

function updateHud(f) {
  const h = state.hello || {};
  const s = f.stats || {};
  const iv = f.interventions || { count: 0, duration: 0 };
  const good = view.good ? s[view.good] ?? 0 : 0;
  const bad = (s.episodes ?? 0) - good - (s.reset ?? 0);
  const rows = [
    ["mode", `${state.mode || "?"} · ${h.policy || ""}`],
    ["control", [tag(f.control === "human" ? "human" : "agent", f.control)]],
    ["episode", `${f.episode} · t ${fmt(f.time)} s`],
    ...view.hud(f),
    ["interventions", `${iv.count} · ${fmt(iv.duration)} s`],
    ["last outcome", f.outcome || "–"],
    ["episodes", `${s.episodes ?? 0} (✓${good} ✗${bad})`],
    ["stream", `${state.fpsReceived} frames/s · render ${state.renderFps} fps at ${state.pixelRatio.toFixed(2)}x`],
  ];
  $("hud").replaceChildren(...rows.map(([k, v]) => {
    const row = document.createElement("div");
    row.className = "row";
    row.append(cell(v, "k", k), cell(v));
    return row;
  }));
  const banner = $("banner");
  const rate = h.rate_hz || h.agent_hz || 30;
  if (f.paused) {
    banner.style.display = "block";
    banner.style.background = "rgba(0,0,0,0.6)";
    banner.textContent = "paused";
  } else if (f.outcome && f.step < 1.5 * rate) {
    banner.style.display = "block";
    const ok = f.outcome === view.good;
    banner.style.background = ok ? "rgba(35,134,54,0.85)"
      : f.outcome === "reset" ? "rgba(80,80,80,0.85)" : "rgba(200,40,40,0.85)";
    banner.textContent = String(f.outcome).replaceAll("_", " ");
  } else {
    banner.style.display = "none";
  }
}

// ------------------------------------------------------------------ replay controls
let seeking = false;
function updateReplay(r) {
  const seek = $("seek");
  seek.max = String(r.length - 1);
  if (!seeking) seek.value = String(r.index);
  $("position").textContent = `${r.index + 1} / ${r.length}`;
  $("playpause").textContent = r.playing ? "pause" : "play";
  state.replay = r;
}
$("seek").addEventListener("input", () => {
  seeking = true;
  send({ type: "seek", index: Number($("seek").value) });
});
$("seek").addEventListener("change", () => { seeking = false; });
$("playpause").addEventListener("click", () => togglePause());

// ------------------------------------------------------------------ socket
let ws = null;
function send(msg) {
  if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(msg));
}
state.send = send;

function onHello(msg) {
  state.hello = msg;
  state.mode = msg.mode;
  const task = msg.task || URBAN;
  MOVE = KEYMAPS[task] || {};
  heldCodes.clear();
  lastHeld = "";
  $("help").textContent = `${HELP[task] || "no keyboard takeover for this task"} · ${COMMON_HELP}`;
  $("replay").style.display = msg.mode === "replay" ? "flex" : "none";
  $("help").style.display = msg.mode === "replay" ? "none" : "block";
}

function connect() {
  const query = TOKEN ? `?token=${encodeURIComponent(TOKEN)}` : "";
  ws = new WebSocket(`ws://${location.host}/ws${query}`);
  ws.onopen = () => { state.connected = true; $("status").textContent = "connected"; };
  ws.onclose = () => {
    state.connected = false;
    $("status").textContent = "disconnected – retrying";
    setTimeout(connect, 1000);
  };
  ws.onmessage = (event) => {
    let msg;
    try {
      msg = JSON.parse(event.data);
      if (msg.type === "frame") setFrame(msg);
      else if (msg.type === "scene") setScene(msg);
      else if (msg.type === "hello") onHello(msg);
      else if (msg.type === "error") {
        state.errors.push(msg);
        console.warn("server rejected a message:", msg);
      }
    } catch (err) { // a malformed message (a damaged recording): skip it, keep the page
      state.badMessages = (state.badMessages || 0) + 1;
      console.warn("could not show a server message:", err);
    }
  };
}

// ------------------------------------------------------------------ keyboard
const heldCodes = new Set();
const pending = new Map(); // input seq -> performance.now() of the key event
let seq = 0;
let lastHeld = "";

// eventTime: the key event's timeStamp (performance.now() timebase), so that the latency
// includes any time the event waited in the page's queue before this handler ran.
function sendHeld(eventTime) {
  const held = [...new Set([...heldCodes].map((c) => MOVE[c]).filter(Boolean))].sort();
  const key = held.join(",");
  if (key === lastHeld) return;
  lastHeld = key;
  seq += 1;
  const now = performance.now();
  const t0 = typeof eventTime === "number" && eventTime > 0 && eventTime <= now ? eventTime : now;
  pending.set(seq, t0);
  send({ type: "input", held, seq, t: Date.now() - (now - t0) });
}

function togglePause() {
  if (state.mode === "replay") send({ type: state.replay && state.replay.playing ? "pause" : "play" });
  else send({ type: "pause" });
}

window.addEventListener("keydown", (e) => {
  if (e.code in MOVE) {
    e.preventDefault();
    if (state.mode !== "play") return;
    heldCodes.add(e.code);
    sendHeld(e.timeStamp);
  } else if (e.code === "KeyP" || (e.code === "Space" && state.mode === "replay")) {
    e.preventDefault();
    if (!e.repeat) togglePause();
  } else if (e.code === "KeyR" && state.mode === "play" && !e.repeat) {
    send({ type: "reset" });
  } else if (e.code === "Escape" && state.mode === "play") {
    heldCodes.clear();
    lastHeld = "";
    send({ type: "release" });
  } else if (e.code === "KeyV" && !e.repeat) {
    chase = !chase;
  }
});
window.addEventListener("keyup", (e) => {
  if (e.code in MOVE && state.mode === "play") {
    heldCodes.delete(e.code);
    sendHeld(e.timeStamp);
  }
});
window.addEventListener("blur", () => {
  heldCodes.clear();
  sendHeld();
});

// ------------------------------------------------------------------ render loop
const camGoal = new THREE.Vector3();
const lookGoal = new THREE.Vector3();
let renderCount = 0;
let dirty = true; // a frame or scene arrived since the last render
let renderWindow = performance.now();
let resized = true;
function resize() {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== Math.floor(w * renderer.getPixelRatio()) ||
      canvas.height !== Math.floor(h * renderer.getPixelRatio())) {
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
    resized = true;
  }
}
function animate() {
  resize();
  // A view may move things between frames (view.tick: true while it does, so it is drawn).
  const moving = view && view.tick ? view.tick(performance.now()) : false;
  if (view && chase) {
    view.camera(true, camGoal, lookGoal);
  } else if (view && view.overview) {
    camGoal.copy(view.overview[0]);
    lookGoal.copy(view.overview[1]);
  } else if (view) {
    view.camera(false, camGoal, lookGoal);
  } else {
    camGoal.set(0, 60, 90);
    lookGoal.set(0, 0, 0);
  }
  // Render on demand: only when new state arrived or the camera is still gliding.
  const gliding = camera.position.distanceToSquared(camGoal) > 1e-4;
  if (dirty || gliding || resized || moving) {
    // Glide, but jump when far off (a new episode that starts elsewhere, a new task).
    if (camera.position.distanceToSquared(camGoal) > 250 * 250) camera.position.copy(camGoal);
    else camera.position.lerp(camGoal, 0.2);
    camera.lookAt(lookGoal);
    renderer.render(scene, camera);
    renderCount += 1;
    state.renders += 1; // renders since the page loaded (tests wait on it, not on the clock)
    dirty = false;
    resized = false;
  }
  const now = performance.now();
  if (now - renderWindow >= 1000) {
    state.renderFps = renderCount;
    adaptResolution(renderCount, state.fpsReceived);
    renderCount = 0;
    renderWindow = now;
  }
  requestAnimationFrame(animate);
}
let behind = 0; // consecutive seconds in which renders fell behind the stream
function adaptResolution(renders, received) {
  // A hidden tab's animation frames are throttled: that is not the renderer falling behind.
  if (document.hidden || received < 10) return;
  behind = renders < 0.9 * received ? behind + 1 : 0;
  if (behind >= 2 && state.pixelRatio > MIN_PIXEL_RATIO) {
    state.pixelRatio = Math.max(MIN_PIXEL_RATIO, state.pixelRatio * 0.7);
    renderer.setPixelRatio(state.pixelRatio);
    behind = 0;
  }
}
camera.position.set(0, 60, 90);
connect();
animate();
