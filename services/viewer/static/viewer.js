// The viewer page: meshcat's Viewer (three.js scene, lights, orbit camera, scene tree) and this
// project's objects built directly with the THREE it exports. Frames arrive over /ws; each is
// acknowledged once drawn (the server sends no more than two ahead of the acks).
"use strict";

const THREE = MeshCat.THREE;
const viewer = new MeshCat.Viewer(document.getElementById("pane"));
viewer.set_property(["Grid"], "visible", false);  // the terrain has its own floor at z = 0
viewer.set_property(["Axes"], "visible", false);
// camera offset from its (followed) origin, in meshcat's y-up camera frame: world (-1.5, -4.0, 1.2),
// beside and a little behind the robot, so terrain ahead does not hide it
viewer.set_property(["Cameras", "default", "rotated", "<object>"], "position", [-1.5, 1.2, 4.0]);
// white lights only (a Lambert surface keeps its colour's proportions, whatever the shading)
const lights = new THREE.Group();
const sun = new THREE.DirectionalLight(0xffffff, 0.3);  // on top of meshcat's own lights
sun.position.set(-2, -3, 6);
lights.add(sun);
viewer.set_object(["Lights", "Atlas"], lights);

const FORCE_SCALE = 0.5 / 1000.0;  // arrow length per newton [m/N]
const S = {  // page state; window.atlasViewer for the snapshot tool and the curious
  scene: null, links: [], ghostLinks: [], frames: 0, drawn: 0, pageDropped: 0, stats: {},
  pending: null, ready: false, last: null, playerDragging: false, footKey: "", adjKey: "", planKey: "",
};
window.atlasViewer = S;

function matrixFromRows(m, a) {  // 4x4 row-major list
  m.set(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9], a[10], a[11], a[12], a[13], a[14], a[15]);
}
function matrixFromPose12(m, p) {  // rotation row-major (9) + position (3)
  m.set(p[0], p[1], p[2], p[9], p[3], p[4], p[5], p[10], p[6], p[7], p[8], p[11], 0, 0, 0, 1);
}

function shapeMesh(s, material) {
  let g;
  if (s.type === "box") g = new THREE.BoxGeometry(s.size[0], s.size[1], s.size[2]);
  else if (s.type === "cylinder") {
    g = new THREE.CylinderGeometry(s.radius, s.radius, s.length, 20);
    g.rotateX(Math.PI / 2);  // three's cylinders run along y, URDF's along z
  } else g = new THREE.SphereGeometry(s.radius, 16, 12);
  const mesh = new THREE.Mesh(g, material);
  mesh.matrixAutoUpdate = false;
  matrixFromRows(mesh.matrix, s.pose);
  return mesh;
}

function buildRobot(desc, ghost) {
  const root = new THREE.Group();
  const links = [];
  const ghostMat = new THREE.MeshLambertMaterial({ color: 0x66ccff, transparent: true, opacity: 0.35,
                                                   depthWrite: false });
  for (const link of desc) {
    const mat = ghost ? ghostMat : new THREE.MeshLambertMaterial({
      color: new THREE.Color(link.colour[0], link.colour[1], link.colour[2]) });
    const g = new THREE.Group();
    g.matrixAutoUpdate = false;
    for (const s of link.shapes) g.add(shapeMesh(s, mat));
    root.add(g);
    links.push(g);
  }
  return [root, links];
}

function buildTerrain(t) {
  const root = new THREE.Group();
  const mat = new THREE.MeshLambertMaterial({ color: 0xc9b38f });
  const edges = new THREE.LineBasicMaterial({ color: 0x7a6a50 });
  for (const b of t.boxes) {
    const g = new THREE.BoxGeometry(b.size[0], b.size[1], b.size[2]);
    const mesh = new THREE.Mesh(g, mat);
    mesh.matrixAutoUpdate = false;
    matrixFromRows(mesh.matrix, b.pose);
    if (b.size[0] < 20) mesh.add(new THREE.LineSegments(new THREE.EdgesGeometry(g), edges));
    root.add(mesh);
  }
  const grid = new THREE.GridHelper(20, 20, 0xa08a68, 0xa08a68);  // 1 m squares on the floor
  grid.rotateX(Math.PI / 2);
  grid.position.set(4, 0, 0.002);
  root.add(grid);
  return root;
}

function sphere(colour, r) {
  const m = new THREE.Mesh(new THREE.SphereGeometry(r, 16, 12), new THREE.MeshLambertMaterial({ color: colour }));
  m.visible = false;
  return m;
}

let robot, ghost, com, comDes, comMeas, cops = [], arrows = [], footsteps, adjusted, comPlan;

function buildScene(sc) {
  S.scene = sc;
  let root;
  [root, S.links] = buildRobot(sc.robot, false);
  robot = root;
  viewer.set_object(["Atlas", "robot"], robot);
  [root, S.ghostLinks] = buildRobot(sc.robot, true);
  ghost = root;
  ghost.visible = false;
  viewer.set_object(["Atlas", "estimate"], ghost);
  viewer.set_object(["Atlas", "terrain"], buildTerrain(sc.terrain));
  const markers = new THREE.Group();
  com = sphere(0xffd700, 0.035);
  comDes = sphere(0x2ecc40, 0.03);
  comMeas = sphere(0xe8262b, 0.03);
  markers.add(com, comDes, comMeas);
  viewer.set_object(["Atlas", "com"], markers);
  const contact = new THREE.Group();
  for (let k = 0; k < 2; k++) {
    cops[k] = sphere(0xc000c0, 0.02);
    arrows[k] = new THREE.ArrowHelper(new THREE.Vector3(0, 0, 1), new THREE.Vector3(), 0.1, 0xc000c0, 0.08, 0.05);
    arrows[k].visible = false;
    contact.add(cops[k], arrows[k]);
  }
  viewer.set_object(["Atlas", "contact"], contact);
  footsteps = new THREE.Group();
  viewer.set_object(["Atlas", "footsteps"], footsteps);
  adjusted = new THREE.Group();
  viewer.set_object(["Atlas", "adjusted"], adjusted);
  comPlan = new THREE.Line(new THREE.BufferGeometry(), new THREE.LineBasicMaterial({ color: 0x2ecc40 }));
  viewer.set_object(["Atlas", "com_plan"], comPlan);
  S.footKey = S.adjKey = S.planKey = "";
  document.getElementById("bar").hidden = sc.mode !== "replay";
  if (sc.t_range) {
    const sl = document.getElementById("slider");
    sl.min = sc.t_range[0];
    sl.max = sc.t_range[1];
  }
}

function setPoses(links, poses) {
  for (let i = 0; i < links.length && i < poses.length; i++) {
    matrixFromPose12(links[i].matrix, poses[i]);
    links[i].matrixWorldNeedsUpdate = true;
  }
}

function place(obj, p) {
  if (p) { obj.position.set(p[0], p[1], p[2]); obj.visible = true; } else obj.visible = false;
}

function soleOutlines(group, steps, colour, filled, dz) {
  group.clear();
  const sole = S.scene.sole;
  const shape = new THREE.PlaneGeometry(sole[0], sole[1]);
  const mat = filled ? new THREE.MeshBasicMaterial({ color: colour, transparent: true, opacity: 0.45,
                                                     side: THREE.DoubleSide, depthWrite: false })
                     : new THREE.LineBasicMaterial({ color: colour });
  const edges = new THREE.EdgesGeometry(shape);
  for (const s of steps) {  // [foot, x, y, z, qx, qy, qz, qw]
    const o = filled ? new THREE.Mesh(shape, mat) : new THREE.LineSegments(edges, mat);
    o.position.set(s[1], s[2], s[3] + dz);
    o.quaternion.set(s[4], s[5], s[6], s[7]);
    group.add(o);
  }
}

function applyFrame(f) {
  setPoses(S.links, f.robot);
  if (f.ghost) { setPoses(S.ghostLinks, f.ghost); ghost.visible = true; } else ghost.visible = false;
  place(com, f.com);
  place(comDes, f.com_desired);
  place(comMeas, f.com_measured);
  for (let k = 0; k < 2; k++) {
    const c = f.feet[k];
    place(cops[k], c ? c.cop : null);
    if (c) {
      const v = new THREE.Vector3(c.force[0], c.force[1], c.force[2]);
      const len = Math.max(v.length() * FORCE_SCALE, 0.01);
      arrows[k].position.set(c.cop[0], c.cop[1], c.cop[2]);
      arrows[k].setDirection(v.normalize());
      arrows[k].setLength(len, Math.min(0.08, 0.4 * len), 0.05);
      arrows[k].visible = true;
    } else arrows[k].visible = false;
  }
  const fk = JSON.stringify(f.footsteps);
  if (fk !== S.footKey) { soleOutlines(footsteps, f.footsteps, 0x3a7bd5, true, 0.004); S.footKey = fk; }
  const ak = JSON.stringify(f.adjusted);
  if (ak !== S.adjKey) { soleOutlines(adjusted, f.adjusted, 0xff8c1a, false, 0.008); S.adjKey = ak; }
  const pk = JSON.stringify(f.com_plan);
  if (pk !== S.planKey) {
    comPlan.geometry.dispose();
    comPlan.geometry = new THREE.BufferGeometry().setFromPoints(f.com_plan.map(p => new THREE.Vector3(p[0], p[1], p[2])));
    S.planKey = pk;
  }
  if (document.getElementById("follow").checked) {
    const p = f.robot[S.scene.pelvis_index];
    const m = new THREE.Matrix4().makeTranslation(p[9], p[10], p[11] - 0.3);
    viewer.set_transform(["Cameras", "default"], m.toArray());
  }
  if (f.player) updateBar(f.player);
  S.last = f;
  viewer.set_dirty();
}

function infoText() {
  const f = S.last;
  const st = S.stats;
  const lines = [];
  if (f) lines.push(`t ${f.t.toFixed(3)} s  tick ${f.tick}${f.fell ? "  FELL" : ""}`);
  lines.push(`frames drawn ${S.drawn}, dropped: server ${st.dropped ?? 0}, page ${S.pageDropped}`);
  if (st.lcm_missed_ticks !== undefined) lines.push(`LCM ticks missed ${st.lcm_missed_ticks}`);
  if (S.scene) lines.push(`terrain ${S.scene.terrain.name}  (${S.scene.mode})`);
  if (f) lines.push(`estimate ${f.ghost ? "shown" : "none"}, controller ${f.com_desired ? "running" : "none"}`);
  return lines.join("\n");
}

let ws = null;

function send(msg) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(msg)); }

function updateBar(p) {
  document.getElementById("play").textContent = p.playing ? "pause" : "play";
  document.getElementById("time").textContent = `${p.t.toFixed(3)} / ${p.t1.toFixed(2)} s`;
  if (!S.playerDragging) document.getElementById("slider").value = p.t;
  S.playing = p.playing;
}

function connect() {
  ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "scene") buildScene(msg);
    else if (msg.type === "stats") S.stats = msg;
    else if (msg.type === "frame") {
      S.frames++;
      if (S.pending) { S.pageDropped++; send({ type: "ack" }); }  // replaced unseen: still acknowledged
      S.pending = msg;
    }
  };
  ws.onclose = () => {
    document.getElementById("info").textContent = "disconnected; retrying...";
    setTimeout(connect, 1000);
  };
}

function loop() {
  requestAnimationFrame(loop);
  if (S.pending && S.scene) {
    const f = S.pending;
    S.pending = null;
    applyFrame(f);
    viewer.render();
    S.drawn++;
    S.ready = true;
    send({ type: "ack" });
  }
  document.getElementById("info").textContent = infoText();
}

// Screen position [px] of the drawn pelvis origin (the snapshot test looks for robot pixels there).
S.pelvisPixel = function () {
  const g = S.links[S.scene.pelvis_index];
  robot.updateMatrixWorld(true);
  viewer.camera.updateMatrixWorld(true);
  const v = new THREE.Vector3().setFromMatrixPosition(g.matrixWorld).project(viewer.camera);
  const c = viewer.renderer.domElement;
  return [(v.x + 1) / 2 * c.clientWidth, (1 - v.y) / 2 * c.clientHeight];
};

document.getElementById("play").onclick = () => send({ type: "control", action: S.playing ? "pause" : "play" });
document.getElementById("speed").onchange = (e) => send({ type: "control", action: "speed", speed: e.target.value });
const slider = document.getElementById("slider");
slider.oninput = () => { S.playerDragging = true; send({ type: "control", action: "seek", t: slider.value }); };
slider.onchange = () => { S.playerDragging = false; };

connect();
loop();
