// The nsdp editor page (SPEC 10): WebGL2 view, handle picking and dragging, the server's /api.
// Handles are kept as a SPEC 5 handle file in mesh units: each group is {vertices, offset, rotate} (moving;
// rotate null or {axis, degrees, pivot}) or {vertices} (pinned), so the exported file replays with `nsdp deform`.
'use strict';

const $ = (id) => document.getElementById(id);
const COLORS = { free: [0.78, 0.74, 0.69], move: [1.0, 0.5, 0.08], pin: [0.22, 0.48, 1.0], active: [1.0, 0.85, 0.2] };

const state = {
  mesh: null,        // {name, source: Float32Array, faces: Uint32Array, regions, session, diag, center}
  current: null,     // Float32Array: the positions shown
  groups: [],        // [{vertices: [i...], offset: [x,y,z] | null, rotate: {axis, degrees, pivot} | null}]
  owner: null,       // Int32Array: group of each vertex, -1 = free
  undo: [],
  method: 'nsdp',
  seq: 0,            // handle state generation, bumped on every change
  shownSeq: -1,
  inflight: false,
  pending: false,
  activeGroup: -1,
  selected: -1,      // the moving group whose pivot is shown in rotate mode (the last one placed or dragged)
  lastReply: null,
  regionNames: null, // the region presets in SPEC 5 order (from /api/info)
  previews: 0,       // answers shown that were previews (drag updates without the network)
  lastFull: 0,       // when the last full answer (network + refinement) was shown, performance.now()
};

// ---------- small linear algebra (column-major 4x4, as WebGL expects) ----------
const V = {
  sub: (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]],
  add: (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]],
  scale: (a, s) => [a[0] * s, a[1] * s, a[2] * s],
  dot: (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2],
  cross: (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]],
  norm: (a) => Math.hypot(a[0], a[1], a[2]),
  unit: (a) => { const n = V.norm(a) || 1; return [a[0] / n, a[1] / n, a[2] / n]; },
};

// Unit quaternions [w, x, y, z] for the turn of a handle (SPEC 5 `rotate`).
const Q = {
  fromAxisDegrees: (axis, degrees) => {
    const u = V.unit(axis), h = degrees * Math.PI / 360, s = Math.sin(h);
    return [Math.cos(h), u[0] * s, u[1] * s, u[2] * s];
  },
  mul: (p, q) => [p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3], p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2],
    p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1], p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0]],
  apply: (q, v) => {
    const u = [q[1], q[2], q[3]], t = V.scale(V.cross(u, v), 2);
    return V.add(V.add(v, V.scale(t, q[0])), V.cross(u, t));
  },
  conj: (q) => [q[0], -q[1], -q[2], -q[3]],
  // {axis, degrees} with degrees in [0, 180]; a turn too small to have an axis keeps `fallback`.
  toAxisDegrees: (q, fallback) => {
    const w = q[0] < 0 ? q.map((c) => -c) : q, n = Math.hypot(w[1], w[2], w[3]);
    if (n < 1e-12) return { axis: fallback, degrees: 0 };
    return { axis: [w[1] / n, w[2] / n, w[3] / n], degrees: 2 * Math.atan2(n, w[0]) * 180 / Math.PI };
  },
};

function perspective(fovy, aspect, near, far) {
  const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
  return [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0];
}

function lookAt(eye, target, up) {
  const z = V.unit(V.sub(eye, target)), x = V.unit(V.cross(up, z)), y = V.cross(z, x);
  return [x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
    -V.dot(x, eye), -V.dot(y, eye), -V.dot(z, eye), 1];
}

function multiply(a, b) {
  const out = new Array(16).fill(0);
  for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) for (let k = 0; k < 4; k++) out[c * 4 + r] += a[k * 4 + r] * b[c * 4 + k];
  return out;
}

// ---------- camera: orbit around a target, z up (SPEC 4's convention: the animal faces −y) ----------
const camera = { target: [0, 0, 0], yaw: 0.6, pitch: 0.25, dist: 3, fovy: 0.7 };

// The camera orbits in model-space axes (z up); a y-up file (glTF) shows them as (x, z, −y), the inverse of
// SPEC 4's `(x, y, z) ↦ (x, −z, y)`, so every mesh stands upright facing the same way.
function meshAxes(v) { return state.mesh && state.mesh.up === 'y' ? [v[0], v[2], -v[1]] : v; }
function worldUp() { return meshAxes([0, 0, 1]); }

function cameraFrame() {
  const c = Math.cos(camera.pitch), s = Math.sin(camera.pitch);
  const dir = meshAxes([c * Math.cos(camera.yaw), c * Math.sin(camera.yaw), s]);
  const eye = V.add(camera.target, V.scale(dir, camera.dist));
  const forward = V.scale(dir, -1);
  const right = V.unit(V.cross(forward, worldUp()));
  const up = V.cross(right, forward);
  return { eye, forward, right, up };
}

function resetView() {
  if (!state.mesh) return;
  camera.target = state.mesh.center.slice();
  camera.dist = state.mesh.diag * 1.25;
  camera.yaw = 0.6; camera.pitch = 0.25;
  draw();
}

// A ray through the canvas pixel (x, y).
function ray(x, y) {
  const canvas = $('view'), f = cameraFrame();
  const h = Math.tan(camera.fovy / 2), w = h * canvas.clientWidth / canvas.clientHeight;
  const u = (2 * x / canvas.clientWidth - 1) * w, v = (1 - 2 * y / canvas.clientHeight) * h;
  return { origin: f.eye, dir: V.unit(V.add(f.forward, V.add(V.scale(f.right, u), V.scale(f.up, v)))) };
}

// The canvas pixel of a world point.
function project(p) {
  const canvas = $('view'), f = cameraFrame(), d = V.sub(p, f.eye);
  const z = V.dot(d, f.forward), h = Math.tan(camera.fovy / 2), w = h * canvas.clientWidth / canvas.clientHeight;
  return [(V.dot(d, f.right) / z / w + 1) * canvas.clientWidth / 2, (1 - V.dot(d, f.up) / z / h) * canvas.clientHeight / 2];
}

// ---------- WebGL2 ----------
const gl = $('view').getContext('webgl2', { antialias: true, preserveDrawingBuffer: true });
const render = {};

function initGL() {
  if (!gl) { setStatus('This browser has no WebGL2.', true); return; }
  const vs = `#version 300 es
    in vec3 position; in vec3 normal; in vec3 color;
    uniform mat4 mvp; out vec3 vNormal; out vec3 vColor; out vec3 vPos;
    void main() { vNormal = normal; vColor = color; vPos = position; gl_Position = mvp * vec4(position, 1.0); }`;
  const fs = `#version 300 es
    precision highp float;
    in vec3 vNormal; in vec3 vColor; in vec3 vPos; uniform vec3 eye; out vec4 outColor;
    void main() {
      vec3 n = normalize(vNormal); vec3 l = normalize(eye - vPos);
      float d = abs(dot(n, l)); float rim = pow(1.0 - d, 3.0) * 0.15;
      vec3 c = vColor * (0.28 + 0.72 * d) + rim + pow(d, 40.0) * 0.12;
      outColor = vec4(pow(c, vec3(1.0 / 1.1)), 1.0);
    }`;
  const shader = (type, src) => {
    const s = gl.createShader(type); gl.shaderSource(s, src); gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
    return s;
  };
  const p = gl.createProgram();
  gl.attachShader(p, shader(gl.VERTEX_SHADER, vs)); gl.attachShader(p, shader(gl.FRAGMENT_SHADER, fs));
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
  render.program = p;
  render.vao = gl.createVertexArray();
  gl.bindVertexArray(render.vao);
  for (const name of ['position', 'normal', 'color']) {
    render[name] = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, render[name]);
    const loc = gl.getAttribLocation(p, name);
    gl.enableVertexAttribArray(loc);
    gl.vertexAttribPointer(loc, 3, gl.FLOAT, false, 0, 0);
  }
  render.index = gl.createBuffer();
  render.mvp = gl.getUniformLocation(p, 'mvp');
  render.eye = gl.getUniformLocation(p, 'eye');
  gl.enable(gl.DEPTH_TEST);
}

function vertexNormals(pos, faces) {
  const n = new Float32Array(pos.length);
  for (let f = 0; f < faces.length; f += 3) {
    const a = faces[f] * 3, b = faces[f + 1] * 3, c = faces[f + 2] * 3;
    const e1 = [pos[b] - pos[a], pos[b + 1] - pos[a + 1], pos[b + 2] - pos[a + 2]];
    const e2 = [pos[c] - pos[a], pos[c + 1] - pos[a + 1], pos[c + 2] - pos[a + 2]];
    const fn = V.cross(e1, e2);
    for (const v of [a, b, c]) { n[v] += fn[0]; n[v + 1] += fn[1]; n[v + 2] += fn[2]; }
  }
  return n;
}

function uploadGeometry() {
  const m = state.mesh;
  gl.bindVertexArray(render.vao);
  gl.bindBuffer(gl.ARRAY_BUFFER, render.position);
  gl.bufferData(gl.ARRAY_BUFFER, state.current, gl.DYNAMIC_DRAW);
  gl.bindBuffer(gl.ARRAY_BUFFER, render.normal);
  gl.bufferData(gl.ARRAY_BUFFER, vertexNormals(state.current, m.faces), gl.DYNAMIC_DRAW);
  gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, render.index);
  gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, m.faces, gl.STATIC_DRAW);
  uploadColors();
}

function uploadColors() {
  const n = state.owner.length, colors = new Float32Array(n * 3);
  for (let i = 0; i < n; i++) {
    const g = state.owner[i];
    const c = g < 0 ? COLORS.free : g === state.activeGroup ? COLORS.active : state.groups[g].offset ? COLORS.move : COLORS.pin;
    colors.set(c, i * 3);
  }
  gl.bindBuffer(gl.ARRAY_BUFFER, render.color);
  gl.bufferData(gl.ARRAY_BUFFER, colors, gl.DYNAMIC_DRAW);
}

function draw() {
  const canvas = $('view'), dpr = window.devicePixelRatio || 1;
  const w = Math.round(canvas.clientWidth * dpr), h = Math.round(canvas.clientHeight * dpr);
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  gl.viewport(0, 0, w, h);
  gl.clearColor(0.125, 0.14, 0.17, 1);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
  if (!state.mesh) { placePivot(); return; }
  const f = cameraFrame(), d = state.mesh.diag;
  const mvp = multiply(perspective(camera.fovy, w / h, camera.dist * 0.01 + d * 0.001, camera.dist + d * 4),
    lookAt(f.eye, camera.target, worldUp()));
  gl.useProgram(render.program);
  gl.uniformMatrix4fv(render.mvp, false, mvp);
  gl.uniform3fv(render.eye, f.eye);
  gl.bindVertexArray(render.vao);
  gl.drawElements(gl.TRIANGLES, state.mesh.faces.length, gl.UNSIGNED_INT, 0);
  placePivot();
}

// ---------- picking: the nearest triangle the ray hits (Möller–Trumbore), on the shown positions ----------
function pick(x, y) {
  if (!state.mesh) return null;
  const { origin, dir } = ray(x, y), p = state.current, faces = state.mesh.faces;
  let best = null;
  for (let f = 0; f < faces.length; f += 3) {
    const a = faces[f] * 3, b = faces[f + 1] * 3, c = faces[f + 2] * 3;
    const e1 = [p[b] - p[a], p[b + 1] - p[a + 1], p[b + 2] - p[a + 2]];
    const e2 = [p[c] - p[a], p[c + 1] - p[a + 1], p[c + 2] - p[a + 2]];
    const pv = V.cross(dir, e2), det = V.dot(e1, pv);
    if (Math.abs(det) < 1e-12) continue;
    const tv = [origin[0] - p[a], origin[1] - p[a + 1], origin[2] - p[a + 2]];
    const u = V.dot(tv, pv) / det;
    if (u < 0 || u > 1) continue;
    const qv = V.cross(tv, e1), v = V.dot(dir, qv) / det;
    if (v < 0 || u + v > 1) continue;
    const t = V.dot(e2, qv) / det;
    if (t > 0 && (!best || t < best.t)) best = { t, face: f / 3, bary: [1 - u - v, u, v] };
  }
  if (!best) return null;
  const ids = [0, 1, 2].map((k) => faces[best.face * 3 + k]);
  const at = (arr) => [0, 1, 2].map((k) => ids.reduce((s, id, j) => s + best.bary[j] * arr[id * 3 + k], 0));
  const nearest = ids[best.bary.indexOf(Math.max(...best.bary))];
  return { point: at(state.current), sourcePoint: at(state.mesh.source), vertex: nearest, ids };
}

// ---------- handles ----------
function snapshot() { return JSON.stringify(state.groups); }

function pushUndo() {
  state.undo.push(snapshot());
  if (state.undo.length > 200) state.undo.shift();
}

function rebuildOwner() {
  state.owner.fill(-1);
  state.groups.forEach((g, gi) => g.vertices.forEach((v) => { state.owner[v] = gi; }));
}

// Puts `vertices` in group `target` (a new one when target is -1): a vertex belongs to one group only.
function assign(vertices, moving, target) {
  const set = new Set(vertices);
  for (const g of state.groups) g.vertices = g.vertices.filter((v) => !set.has(v));
  let group = target >= 0 ? state.groups[target] : null;
  if (!group) { group = { vertices: [], offset: moving ? [0, 0, 0] : null, rotate: null }; state.groups.push(group); }
  group.vertices.push(...set);
  state.groups = state.groups.filter((g) => g.vertices.length > 0);
  if (moving) state.selected = state.groups.indexOf(group);
  rebuildOwner();
}

function brushVertices(sourcePoint, nearest) {
  const r = Number($('brush').value) / 100 * state.mesh.diag, src = state.mesh.source, out = [nearest];
  if (r <= 0) return out;
  for (let i = 0; i < src.length / 3; i++) {
    const d = Math.hypot(src[3 * i] - sourcePoint[0], src[3 * i + 1] - sourcePoint[1], src[3 * i + 2] - sourcePoint[2]);
    if (d <= r && i !== nearest) out.push(i);
  }
  return out;
}

function handleFile() {
  const round = (x) => Math.round(x * 1e6) / 1e6;
  const entry = (g) => {
    const e = { vertices: g.vertices.slice().sort((a, b) => a - b) };
    if (g.offset) e.offset = g.offset.map(round);
    if (g.rotate) e.rotate = { axis: g.rotate.axis.map(round), degrees: round(g.rotate.degrees), pivot: g.rotate.pivot.map(round) };
    return e;
  };
  return { space: 'mesh', handles: state.groups.map(entry) };
}

// The centroid of a group's source vertices (SPEC 5's default pivot).
function centroid(g) {
  const src = state.mesh.source, c = [0, 0, 0];
  for (const v of g.vertices) for (let k = 0; k < 3; k++) c[k] += src[3 * v + k];
  return V.scale(c, 1 / Math.max(1, g.vertices.length));
}

function groupPivot(g) { return g.rotate ? g.rotate.pivot : centroid(g); }
function groupTurn(g) { return g.rotate ? Q.fromAxisDegrees(g.rotate.axis, g.rotate.degrees) : [1, 0, 0, 0]; }
// Where the pivot is shown: its image under the group's motion (pivot + offset).
function shownPivot(g) { return V.add(groupPivot(g), g.offset || [0, 0, 0]); }

// A source point p moved by group g: R (p − pivot) + pivot + offset (SPEC 5).
function moved(g, p) {
  if (!g.rotate) return V.add(p, g.offset);
  const c = g.rotate.pivot;
  return V.add(V.add(Q.apply(groupTurn(g), V.sub(p, c)), c), g.offset);
}

// Moving handle vertices shown where the next answer will put them.
function placeHandles() {
  const src = state.mesh.source;
  for (const g of state.groups) {
    if (!g.offset) continue;
    for (const v of g.vertices) state.current.set(moved(g, [src[3 * v], src[3 * v + 1], src[3 * v + 2]]), 3 * v);
  }
}

// The selected moving group (rotate mode turns it), or null.
function selectedGroup() {
  const g = state.groups[state.selected];
  return g && g.offset ? g : null;
}

function rotateMode() { return $('rotatemode').checked; }

// The pivot marker over the canvas: shown in rotate mode for the selected moving group.
function placePivot() {
  const marker = $('pivot'), g = state.mesh && rotateMode() ? selectedGroup() : null;
  marker.hidden = !g;
  if (!g) return;
  const [x, y] = project(shownPivot(g));
  marker.style.left = `${x}px`; marker.style.top = `${y}px`;
}

function handlesChanged() {
  state.seq++;
  uploadColors();
  updateReplay();
  requestDeform();   // with no handles too: what Export OBJ and `nsdp deform` give for an empty handle list
}

// ---------- server ----------
async function api(path, body) {
  const type = body instanceof ArrayBuffer ? 'application/octet-stream' : 'application/json';
  const init = body === undefined ? {} : { method: 'POST', body, headers: { 'Content-Type': type } };
  const r = await fetch(path, init);
  if (!r.ok) {
    let message = `${r.status} ${r.statusText}`;
    try { message = (await r.json()).error || message; } catch (_) { /* not JSON */ }
    throw new Error(message);
  }
  return r;
}

function busy(text) {
  $('busy').hidden = !text;
  $('busytext').textContent = text || '';
}

// `bytes`: the file as it is (OBJ, PLY, glTF with embedded buffers, GLB); the server tells them apart.
async function openMesh(bytes, name) {
  busy(`Opening ${name}: the backward network canonicalises it once…`);
  try {
    const r = await (await api('/api/mesh', bytes)).json();
    const source = new Float32Array(r.vertices), n = source.length / 3;
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < n; i++) for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], source[3 * i + k]); hi[k] = Math.max(hi[k], source[3 * i + k]); }
    state.mesh = { name, format: r.format, up: r.up, source, faces: new Uint32Array(r.faces), regions: r.regions, session: r.session,
      diag: V.norm(V.sub(hi, lo)) || 1, center: V.scale(V.add(lo, hi), 0.5) };
    state.current = source.slice();
    state.owner = new Int32Array(n).fill(-1);
    state.groups = []; state.undo = []; state.activeGroup = -1; state.selected = -1; state.seq++;
    $('meshname').textContent = `${name}: ${n} vertices, ${r.faces.length / 3} triangles`;
    const select = $('region');
    select.innerHTML = '';
    for (const region of state.regionNames || Object.keys(r.regions)) {
      const ids = r.regions[region] || [];
      const o = document.createElement('option');
      o.value = region; o.textContent = `${region} (${ids.length})`; o.disabled = ids.length === 0;
      select.appendChild(o);
    }
    uploadGeometry(); resetView(); updateReplay();
    setStatus(`canonicalised in ${r.ms.toFixed(0)} ms (${r.cloud}-point cloud)`);
  } catch (e) {
    setStatus(`could not open ${name}: ${e.message}`, true);
  } finally {
    busy(null);
  }
}

// One request at a time; while it runs, changes only mark the state pending, and the newest state is sent
// next (latest wins: intermediate drag positions are skipped, a reply for an older state is not shown once
// a newer one has been).
function requestDeform() {
  state.pending = true;
  if (!state.inflight) pump();
}

async function pump() {
  state.inflight = true;
  while (state.pending && state.mesh) {
    state.pending = false;
    const seq = state.seq, session = state.mesh.session, method = state.method;
    // While a handle is dragged the server refines its last network prediction toward the new handle
    // positions (fast), with a full update (the network) every FULL_EVERY_MS so a long drag shows the
    // network's shape; on release the network runs again and the mesh settles.
    const preview = (drag.mode === 'handle' || drag.mode === 'rotate') && performance.now() - state.lastFull < FULL_EVERY_MS;
    const body = JSON.stringify({ session, method, handles: handleFile(), preview });
    const t0 = performance.now();
    try {
      const buf = await (await api('/api/deform', body)).arrayBuffer();
      if (!state.mesh || state.mesh.session !== session || seq < state.shownSeq) continue;
      const n = new DataView(buf).getUint32(0, true);
      const info = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
      const positions = new Float32Array(buf, 4 + Math.ceil(n / 4) * 4, info.vertices * 3);
      state.current = positions.slice();
      if (seq !== state.seq) placeHandles();   // an older state: keep the handles where the pointer put them
      state.shownSeq = seq;
      state.lastReply = info;
      if (info.preview) state.previews++;
      else state.lastFull = performance.now();
      uploadGeometry(); draw();
      showReply(info, performance.now() - t0, seq === state.seq && !state.pending);
    } catch (e) {
      setStatus(e.message, true);
    }
  }
  state.inflight = false;
  document.body.dataset.settled = String(state.shownSeq === state.seq);
}

const FULL_EVERY_MS = 1500;

const METHOD_NAMES = { nsdp: 'nsdp + refinement', raw: 'network only', arap: 'ARAP', harmonic: 'harmonic' };

function showReply(info, roundTrip, settled) {
  const b = info.before, a = info.after;
  const missBefore = info.method === 'nsdp' && !info.preview ? `network missed by ${b.rms.toFixed(4)} RMS, ${b.max.toFixed(4)} max\n` : '';
  const what = info.preview ? `${METHOD_NAMES[info.method]} (dragging: the last prediction refined)` : METHOD_NAMES[info.method];
  setStatus(`${what}: ${info.ms.toFixed(0)} ms on the server, ${roundTrip.toFixed(0)} ms round trip${settled ? '' : ' …'}\n` +
    `${a.count} handle vertices; ${missBefore}miss ${a.rms.toFixed(4)} RMS, ${a.max.toFixed(4)} max (model units)`);
}

function setStatus(text, error) {
  $('status').textContent = text;
  $('status').classList.toggle('error', !!error);
}

function updateReplay() {
  const name = state.mesh ? state.mesh.name : 'MESH.obj';
  const extra = { nsdp: '', raw: ' --refine none', arap: ' --method arap', harmonic: ' --method harmonic' }[state.method];
  const ext = state.mesh ? state.mesh.format : 'obj';
  $('replay').textContent = `replay: nsdp deform --mesh ${name} --handles handles.json -o out.${ext}${extra}`;
}

function download(blob, filename) {
  const a = document.createElement('a');
  a.href = URL.createObjectURL(blob); a.download = filename;
  document.body.appendChild(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 1000);
}

// ---------- pointer interaction ----------
const drag = { mode: null, x: 0, y: 0, moved: false, group: -1, plane: null, startOffset: null, startRotate: null, button: 0 };

function onPointerDown(e) {
  if (!state.mesh) return;
  $('view').setPointerCapture(e.pointerId);
  Object.assign(drag, { x: e.offsetX, y: e.offsetY, moved: false, button: e.button, mode: 'pending' });
  if (e.button === 0 && !e.shiftKey && !e.altKey) {
    const hit = pick(e.offsetX, e.offsetY) || nearHandle(e.offsetX, e.offsetY);
    const g = hit ? hitGroup(hit) : -1;
    if (g >= 0 && state.groups[g].offset) {
      pushUndo();
      const group = state.groups[g];
      Object.assign(drag, { mode: rotateMode() ? 'rotate' : 'handle', group: g, plane: hit.point, startOffset: group.offset.slice(),
        startRotate: group.rotate ? JSON.parse(JSON.stringify(group.rotate)) : null });
      state.activeGroup = g; state.selected = g; uploadColors(); draw();
      state.lastFull = performance.now();   // the shown prediction is for these handles: preview from it first
      return;
    }
  }
  drag.mode = e.button === 2 || e.shiftKey ? 'pan' : 'orbit';
}

// A handle vertex (moving ones only unless `pins`) within 8 pixels of (x, y), as a hit: thin parts are
// easy to miss by a pixel.
function nearHandle(x, y, pins) {
  let best = null, bestD = 64;
  state.groups.forEach((g) => {
    if (!g.offset && !pins) return;
    for (const v of g.vertices) {
      const p = [0, 1, 2].map((k) => state.current[3 * v + k]), [px, py] = project(p);
      const d = (px - x) ** 2 + (py - y) ** 2;
      if (d < bestD) { bestD = d; best = { point: p, vertex: v, ids: [v] }; }
    }
  });
  return best;
}

// The moving group under the hit: one of the triangle's vertices, or any within a brush of the hit point.
function hitGroup(hit) {
  for (const v of [hit.vertex, ...hit.ids]) if (state.owner[v] >= 0) return state.owner[v];
  return -1;
}

function onPointerMove(e) {
  if (!drag.mode) return;
  const dx = e.offsetX - drag.x, dy = e.offsetY - drag.y;
  if (Math.abs(dx) + Math.abs(dy) > 3) drag.moved = true;
  if (drag.mode === 'rotate') {
    turnGroup(e.offsetX, e.offsetY);
    placeHandles(); uploadGeometry(); draw();
    state.seq++;
    requestDeform();
    return;
  }
  if (drag.mode === 'handle') {
    const f = cameraFrame(), r = ray(e.offsetX, e.offsetY);
    const t = V.dot(V.sub(drag.plane, r.origin), f.forward) / V.dot(r.dir, f.forward);
    const delta = V.sub(V.add(r.origin, V.scale(r.dir, t)), drag.plane);
    state.groups[drag.group].offset = V.add(drag.startOffset, delta);
    // The handle follows the pointer at once; the server's answer then moves the rest.
    placeHandles(); uploadGeometry(); draw();
    state.seq++;
    requestDeform();
    return;
  }
  if (!drag.moved) return;
  drag.x = e.offsetX; drag.y = e.offsetY;
  if (drag.mode === 'orbit') {
    camera.yaw -= dx * 0.008;
    camera.pitch = Math.max(-1.5, Math.min(1.5, camera.pitch + dy * 0.008));
  } else {
    const f = cameraFrame(), s = camera.dist * Math.tan(camera.fovy / 2) * 2 / $('view').clientHeight;
    camera.target = V.add(camera.target, V.add(V.scale(f.right, -dx * s), V.scale(f.up, dy * s)));
  }
  draw();
}

// Rotate mode: the dragged group turns through its shown pivot by the angle the pointer swept around the
// pivot on screen (counter-clockwise on screen = counter-clockwise as seen), after the turn it had when the
// drag began; pivot and offset stay. The axis is the view axis, or the mesh's up axis (pointing toward the
// viewer's side, so the sense of the turn is the one seen).
function turnGroup(x, y) {
  const g = state.groups[drag.group], start = drag.startRotate;
  const [px, py] = project(shownPivot(g));
  const swept = Math.atan2(drag.y - py, drag.x - px) - Math.atan2(y - py, x - px);
  const toViewer = V.scale(cameraFrame().forward, -1), up = worldUp();
  const view = $('turnaxis').value === 'up' ? V.scale(up, V.dot(up, toViewer) < 0 ? -1 : 1) : toViewer;
  const before = start ? Q.fromAxisDegrees(start.axis, start.degrees) : [1, 0, 0, 0];
  const turn = Q.toAxisDegrees(Q.mul(Q.fromAxisDegrees(view, swept * 180 / Math.PI), before), view);
  g.rotate = { axis: turn.axis, degrees: turn.degrees, pivot: start ? start.pivot.slice() : centroid(g) };
}

// Dragging the pivot marker moves the selected group's pivot in the view plane, the group's motion kept:
// with p ↦ R (p − c) + c + o, a pivot c' = c + Rᵀ (d' − d) shown at d' needs o' = d' − c'.
const pivotDrag = { group: null, plane: null, moved: false };

function onPivotDown(e) {
  const g = selectedGroup();
  if (!g) return;
  e.stopPropagation();
  $('pivot').setPointerCapture(e.pointerId);
  pushUndo();
  Object.assign(pivotDrag, { group: g, plane: shownPivot(g), moved: false });
}

function onPivotMove(e) {
  const g = pivotDrag.group;
  if (!g) return;
  const view = $('view').getBoundingClientRect(), f = cameraFrame();
  const r = ray(e.clientX - view.left, e.clientY - view.top);
  const t = V.dot(V.sub(pivotDrag.plane, r.origin), f.forward) / V.dot(r.dir, f.forward);
  const target = V.add(r.origin, V.scale(r.dir, t)), from = shownPivot(g);
  const turn = groupTurn(g), c = V.add(groupPivot(g), Q.apply(Q.conj(turn), V.sub(target, from)));
  g.rotate = g.rotate ? { ...g.rotate, pivot: c } : { axis: V.scale(f.forward, -1), degrees: 0, pivot: c };
  g.offset = V.sub(target, c);
  pivotDrag.moved = true;
  placePivot();
}

function onPivotUp() {
  if (!pivotDrag.group) return;
  pivotDrag.group = null;
  if (!pivotDrag.moved) { state.undo.pop(); return; }
  handlesChanged();
}

function onPointerUp(e) {
  const mode = drag.mode;
  drag.mode = null;
  if (mode === 'handle' || mode === 'rotate') {
    state.activeGroup = -1;
    if (!drag.moved) state.undo.pop();
    updateReplay();
    uploadColors(); draw();
    requestDeform();   // the release position is always computed (settles)
    return;
  }
  if (drag.moved || e.button !== 0 || !state.mesh) return;
  const hit = pick(e.offsetX, e.offsetY) || (e.altKey ? nearHandle(e.offsetX, e.offsetY, true) : null);
  if (!hit) return;
  if (e.altKey) {
    const near = nearHandle(e.offsetX, e.offsetY, true);
    const g = near ? hitGroup(near) : hitGroup(hit);
    if (g < 0) return;
    pushUndo();
    state.groups.splice(g, 1); state.selected = -1; rebuildOwner(); handlesChanged();
    return;
  }
  const moving = document.querySelector('input[name=tool]:checked').value === 'move';
  pushUndo();
  const last = e.shiftKey ? state.groups.length - 1 : -1;
  assign(brushVertices(hit.sourcePoint, hit.vertex), moving, last);
  handlesChanged();
}

function onWheel(e) {
  e.preventDefault();
  camera.dist *= Math.exp(e.deltaY * 0.001);
  draw();
}

// ---------- wiring ----------
function undo() {
  if (!state.undo.length) return;
  state.groups = JSON.parse(state.undo.pop());
  rebuildOwner();
  handlesChanged();
  draw();
}

function addRegion(moving) {
  const name = $('region').value, ids = state.mesh && state.mesh.regions[name];
  if (!ids || !ids.length) return;
  pushUndo();
  assign(ids, moving, -1);
  handlesChanged();
}

// The file name without its mesh extension.
function stem(name) { return name.replace(/\.(obj|ply|gltf|glb)$/i, ''); }

// The deformed mesh in the opened file's own format (`/api/export`), or as OBJ (`/api/export.obj`).
async function exportMesh(asObj) {
  if (!state.mesh) return;
  try {
    const body = JSON.stringify({ session: state.mesh.session, method: state.method, handles: handleFile() });
    const r = await api(asObj ? '/api/export.obj' : '/api/export', body);
    const ext = asObj ? 'obj' : state.mesh.format;
    download(new Blob([await r.arrayBuffer()], { type: r.headers.get('Content-Type') || 'application/octet-stream' }),
      `${stem(state.mesh.name)}_deformed.${ext}`);
  } catch (e) { setStatus(e.message, true); }
}

function readFile(file) {
  const reader = new FileReader();
  reader.onload = () => openMesh(reader.result, file.name);
  reader.readAsArrayBuffer(file);
}

function wire() {
  const canvas = $('view');
  canvas.addEventListener('pointerdown', onPointerDown);
  canvas.addEventListener('pointermove', onPointerMove);
  canvas.addEventListener('pointerup', onPointerUp);
  canvas.addEventListener('pointercancel', onPointerUp);
  canvas.addEventListener('wheel', onWheel, { passive: false });
  canvas.addEventListener('contextmenu', (e) => e.preventDefault());
  window.addEventListener('resize', draw);
  window.addEventListener('keydown', (e) => {
    if ((e.ctrlKey || e.metaKey) && e.key === 'z') { e.preventDefault(); undo(); }
    else if (e.key === 'r' && !e.ctrlKey && !e.metaKey && !e.altKey) {
      document.querySelector(`input[name=dragmode][value=${rotateMode() ? 'move' : 'rotate'}]`).checked = true;
      draw();
    }
  });
  for (const r of document.querySelectorAll('input[name=dragmode]')) r.addEventListener('change', draw);
  const pivot = $('pivot');
  pivot.addEventListener('pointerdown', onPivotDown);
  pivot.addEventListener('pointermove', onPivotMove);
  pivot.addEventListener('pointerup', onPivotUp);
  pivot.addEventListener('pointercancel', onPivotUp);
  $('file').addEventListener('change', (e) => e.target.files[0] && readFile(e.target.files[0]));
  window.addEventListener('dragover', (e) => { e.preventDefault(); document.body.classList.add('dragover'); });
  window.addEventListener('dragleave', () => document.body.classList.remove('dragover'));
  window.addEventListener('drop', (e) => {
    e.preventDefault(); document.body.classList.remove('dragover');
    if (e.dataTransfer.files[0]) readFile(e.dataTransfer.files[0]);
  });
  const showBrush = () => { $('brushval').textContent = `${$('brush').value} % of the size`; };
  $('brush').addEventListener('input', showBrush); showBrush();
  $('regionmove').addEventListener('click', () => addRegion(true));
  $('regionpin').addEventListener('click', () => addRegion(false));
  $('undo').addEventListener('click', undo);
  $('clear').addEventListener('click', () => { if (state.mesh && state.groups.length) { pushUndo(); state.groups = []; state.selected = -1; rebuildOwner(); handlesChanged(); } });
  $('reset').addEventListener('click', resetView);
  $('method').addEventListener('change', (e) => { state.method = e.target.value; state.seq++; updateReplay(); if (state.mesh && state.groups.length) requestDeform(); });
  $('exportmesh').addEventListener('click', () => exportMesh(false));
  $('exportobj').addEventListener('click', () => exportMesh(true));
  $('exporthandles').addEventListener('click', () => download(new Blob([JSON.stringify(handleFile(), null, 1)], { type: 'application/json' }), 'handles.json'));
}

async function main() {
  initGL(); wire(); draw(); updateReplay();
  try {
    const info = await (await api('/api/info')).json();
    state.regionNames = info.regions;   // SPEC 5 order
    if (info.mesh) await openMesh(await (await api('/api/initial')).arrayBuffer(), info.mesh);
    else setStatus('Open or drop a mesh (OBJ, PLY, glTF, GLB) to start.');
  } catch (e) { setStatus(e.message, true); }
  document.body.dataset.ready = 'true';
}

// The page's own test hooks (tools/web_smoke.sh drives the page through them).
window.nsdpEditor = { state, camera, project, pick, handleFile, shownPivot, moved };
main();
