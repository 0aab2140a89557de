// Wiring: the token, the socket, the panels. Everything the robot says arrives as state/plan
// messages over /ws; everything the operator does goes out over HTTP (e-stop over both).

import { Api, ApiError, takeTokenFromLocation } from './api.js';
import { Socket, jpegComment } from './ws.js';
import { drawTopDown } from './topdown.js';
import { drawEnergyChart } from './chart.js';
import { DriveController, KEYMAP } from './drive.js';

const $ = (id) => document.getElementById(id);

const api = new Api(takeTokenFromLocation());
const socket = new Socket(() => api.token);
let state = null;
let watchOnly = false;   // a view token: watch and stop, never control (the server says so at auth)
let plan = null;
let goals = { goals: [], active: null };
const thumbUrls = new Map();   // goal id → object URL of its thumbnail (goals never change)
let goalImage = { id: null, url: null };

// ---- messages to the operator -----------------------------------------------------------------

let messageTimer = null;
function say(text, kind = 'error', ms = 8000) {
  const el = $('message');
  el.textContent = text;
  el.dataset.kind = kind;
  el.hidden = false;
  clearTimeout(messageTimer);
  if (ms) messageTimer = setTimeout(() => { el.hidden = true; }, ms);
}

function errorText(e) {
  if (e instanceof ApiError) {
    if (e.status === 401) return 'The token was refused (401): open the URL the server printed, or enter the token again.';
    if (e.status === 0) return e.detail;
    return `${e.error || 'error'} (${e.status})${e.detail ? ': ' + e.detail : ''}`;
  }
  return e.message || String(e);
}

/** Runs an operator action, showing its error (the server's detail) if it fails. */
async function act(fn) {
  try { return await fn(); } catch (e) { say(errorText(e)); return undefined; }
}

// ---- token ------------------------------------------------------------------------------------

function askForToken(why) {
  $('token-panel').hidden = false;
  $('token-why').textContent = why;
  $('token-input').focus();
}

$('token-form').addEventListener('submit', (ev) => {
  ev.preventDefault();
  const t = $('token-input').value.trim();
  if (!t) return;
  api.setToken(t);
  $('token-input').value = '';
  $('token-panel').hidden = true;
  connect();
});

api.addEventListener('unauthorized', () => {
  socket.close();
  setConn('unauthorized', 'token refused');
  askForToken('The server refused the token (401). Enter the right one, or open the URL the server printed.');
});

// ---- connection -------------------------------------------------------------------------------

function setConn(stateName, text) {
  const el = $('conn');
  el.dataset.state = stateName;
  el.textContent = text;
}

socket.addEventListener('status', async (ev) => {
  const { state: s, inMs } = ev.detail;
  if (s === 'open') {
    setConn('open', 'connected');
    watchOnly = ev.detail.scope === 'view';
    document.body.dataset.scope = ev.detail.scope;
    $('watch-only').hidden = !watchOnly;
    if (watchOnly) drive.clear();
    refreshGoals();
    if (api.lease && !watchOnly) api.renew().catch(() => {});
  } else if (s === 'connecting') {
    setConn('connecting', 'connecting…');
  } else if (s === 'reconnecting') {
    setConn('reconnecting', `reconnecting in ${(inMs / 1000).toFixed(1)} s`);
    // A refused cookie looks like a plain failure to the browser: ask over HTTP whether it is the token.
    api.get('/api/v1/state').catch(() => {});
  } else if (s === 'unauthorized') {
    setConn('unauthorized', 'token refused');
    askForToken('The server refused the token. Enter the right one.');
  }
});

function connect() {
  if (!api.token) {
    setConn('unauthorized', 'no token');
    askForToken('Open the URL the server printed (…/#token=…), or paste the token here.');
    return;
  }
  socket.connect();
}

// ---- camera -----------------------------------------------------------------------------------

// Frames can arrive faster than they decode: every URL that was replaced is revoked once a newer
// frame has loaded (or failed), so none leaks.
let replacedUrls = [], cameraUrl = null, cameraFrames = 0, fpsFrames = 0, fpsT0 = performance.now();
let cameraMeta = null;  // the newest frame's COM segment: its quality, size and stream level
socket.addEventListener('camera', (ev) => {
  ev.detail.slice(0, 512).arrayBuffer().then((b) => {
    try { cameraMeta = JSON.parse(jpegComment(new Uint8Array(b)) ?? 'null'); } catch { cameraMeta = null; }
    if (cameraMeta) $('camera').dataset.stamp = String(cameraMeta.t);  // the frame's time on the server's clock
  });
  const img = $('camera');
  if (cameraUrl) replacedUrls.push(cameraUrl);
  cameraUrl = URL.createObjectURL(ev.detail);
  img.onload = img.onerror = () => {
    for (const u of replacedUrls) URL.revokeObjectURL(u);
    replacedUrls = [];
  };
  img.src = cameraUrl;
  img.dataset.frames = String(++cameraFrames);
  const now = performance.now();
  if (now - fpsT0 > 2000) {
    // a slow link is sent smaller frames (the server measures each viewer's link): say so
    const reduced = cameraMeta && cameraMeta.level > 0
      ? ` · reduced for this link (quality ${cameraMeta.quality}, ${cameraMeta.width}×${cameraMeta.height})` : '';
    $('camera-info').textContent = `${((cameraFrames - fpsFrames) / ((now - fpsT0) / 1000)).toFixed(1)} fps${reduced}`;
    $('camera-info').dataset.level = String(cameraMeta?.level ?? 0);
    fpsFrames = cameraFrames;
    fpsT0 = now;
  }
});

// ---- state ------------------------------------------------------------------------------------

const fmt = (v, digits = 2) => (v === null || v === undefined || !Number.isFinite(v) ? '–' : v.toFixed(digits));

socket.addEventListener('state', (ev) => {
  const prevGoal = state?.goal?.id ?? null;
  // the histories come in some state messages only (streams.history_hz): keep the last ones
  const prev = state;
  state = ev.detail;
  if (!('path' in state)) state.path = prev?.path ?? [];
  if (!('energy_history' in state)) state.energy_history = prev?.energy_history ?? [];
  if (!('memory' in state)) state.memory = prev?.memory ?? null;
  checkLease();
  renderState();
  const goalId = state.goal?.id ?? null;
  // another client may change the goal; refetch on a change, and at most every 5 s on a mismatch
  if (goalId !== prevGoal || (goalId !== goals.active && performance.now() - goalsFetchedAt > 5000)) refreshGoals();
  scheduleDraw();
});

socket.addEventListener('plan', (ev) => { plan = ev.detail; scheduleDraw(); renderTimings(); });

function renderState() {
  const s = state;
  const mode = $('mode');
  mode.dataset.mode = s.mode;
  mode.textContent = s.mode;
  const phase = $('phase');
  const phaseText = { scan: 'looking around', turn: 'turning to the goal', verify: 'checking arrival',
    explore: s.memory?.target?.kind === 'goal' ? 'walking to where the goal was seen' : 'exploring' }[s.phase];
  phase.hidden = s.mode !== 'navigating' || !phaseText;
  phase.textContent = phaseText ?? '';
  // plans take longer than the steps a plan executes: the robot keeps walking the extended path
  const rt = s.realtime || {};
  const behind = $('behind');
  behind.hidden = s.mode !== 'navigating' || !rt.planner_behind;
  behind.title = `a plan takes ${fmt(rt.plan_latency_s, 2)} s until its waypoints are sent, longer than the steps it ` +
    `executes: the path being followed is extended while it thinks (${rt.plan_extensions ?? 0} times)`;
  $('estop-latched').hidden = !s.estop;
  renderDrive();
  renderRecording();
  $('estop-release').hidden = !s.estop;
  document.body.dataset.mode = s.mode;
  document.body.dataset.estop = String(!!s.estop);
  document.body.dataset.stateTime = String(s.time);   // the server clock of the newest state
  $('reason').textContent = s.reason || '–';
  $('energy').textContent = s.goal?.id ? fmt(s.goal.energy, 3) : 'no goal';
  $('pose').textContent = s.pose ? `x ${fmt(s.pose.x)} m, y ${fmt(s.pose.y)} m, yaw ${fmt(s.pose.yaw * 180 / Math.PI, 0)}°` : '–';
  $('plans').textContent = `${s.plans ?? 0} (history ${s.history_frames ?? 0} frames)` +
    (rt.plan_interval_s ? `, every ${fmt(rt.plan_interval_s, 2)} s, ${rt.committed_steps ?? 0} steps committed` : '') +
    (rt.navigating_s ? `, stood still ${fmt(100 * (rt.still_ratio ?? 0), 0)} % of the time` : '');
  renderTimings();
  const l = s.link || {};
  document.body.dataset.link = l.kind ?? '';
  const linkEl = $('link');
  linkEl.textContent = `${l.mode ?? l.kind ?? '?'} ${l.ok ? 'ok' : 'NOT OK'}, camera ${fmt(l.camera_age_s)} s, odometry ${fmt(l.odometry_age_s)} s` +
    (l.kind === 'sim' ? `, collisions ${l.collisions ?? 0}` : '') + (l.fault ? ` — ${l.fault}` : '');
  linkEl.classList.toggle('bad', !l.ok);
  // the simulator renders goal views in both sim modes (sim-dds: the server renders the peer's world)
  $('goal-sample').hidden = !(l.mode === 'sim' || l.mode === 'sim-dds' || (l.mode === undefined && l.kind === 'sim'));

  const m = s.mode;
  $('start').disabled = !['idle', 'paused', 'arrived', 'stopped', 'fault'].includes(m) || !s.goal?.id || s.estop;
  $('pause').disabled = m !== 'navigating';
  $('resume').disabled = m !== 'paused' || s.estop;
  $('stop').disabled = !['navigating', 'paused'].includes(m);
  renderLock();
}

function renderTimings() {
  const t = state?.timings || {};
  const r = plan?.timings?.rollout_ms;
  $('timings').textContent = `plan ${fmt(t.plan_ms, 0)} ms, encode ${fmt(t.encode_ms, 0)} ms` +
    (r !== undefined ? `, rollouts ${fmt(r, 0)} ms` : '');
}

/** The state is the truth about the lock: a lease we think we hold but someone else does is gone. */
function checkLease() {
  const c = state.control || { held: false };
  if (!api.lease || performance.now() - api.leaseSetAt < 3000) return;   // a state sent before our grant
  if (!c.held) api.dropLease('the lease expired');
  else if (c.holder !== api.holder) api.dropLease(`control was taken over by ${c.holder}`);
}

function renderLock() {
  const c = state?.control || { held: false };
  const el = $('lock');
  const mine = !!api.lease && c.held;
  el.dataset.held = mine ? 'me' : c.held ? 'other' : 'free';
  el.textContent = mine ? `You hold control (${api.holder}), renewed every ${(api.leaseS / 2).toFixed(1)} s`
    : c.held ? `Held by ${c.holder} (expires in ${fmt(c.expires_in_s, 0)} s)` : 'Nobody holds control';
  $('take-control').disabled = c.held;
  $('force-control').hidden = !c.held || mine;
  $('release-control').disabled = !mine;
}

api.addEventListener('lease', (ev) => {
  if (ev.detail) say(`Control lost: ${ev.detail}`);
  renderLock();
});

// ---- commands ---------------------------------------------------------------------------------

/** Control requests take the lock first when nobody holds it, so a lost link stops the robot. */
async function ensureControl() {
  if (api.lease || !state || state.control?.held) return;
  await api.takeControl(false);
}

const OPS = { start: 'navigation/start', pause: 'navigation/pause', resume: 'navigation/resume', stop: 'navigation/stop' };
for (const [op, path] of Object.entries(OPS)) {
  $(op).addEventListener('click', () => act(async () => {
    await ensureControl();
    await api.post(`/api/v1/${path}`);
  }));
}

// Escape anywhere is an e-stop too (a stop by accident is safe; a stop that cannot be found is not).
document.addEventListener('keydown', (ev) => { if (ev.key === 'Escape' && !ev.repeat) $('estop').click(); });

$('estop').addEventListener('click', async () => {
  drive.clear();   // held keys stop sending (the e-stop ends driving on the server anyway)
  // Both paths at once, so that either one being up stops the robot. No lock needed.
  const viaWs = socket.isOpen ? socket.command('estop').then((r) => { if (!r.ok) throw new Error(r.detail || r.error); })
    : Promise.reject(new Error('socket closed'));
  const viaHttp = api.request('POST', '/api/v1/estop');
  const results = await Promise.allSettled([viaWs, viaHttp]);
  if (results.every((r) => r.status === 'rejected')) {
    say(`E-STOP NOT CONFIRMED: ${errorText(results[1].reason)}. Use the robot's own stop!`, 'error', 0);
  } else {
    say('E-stop sent: the robot stops and the stop latches until released.', 'info', 5000);
  }
});

$('estop-release').addEventListener('click', () => act(async () => {
  await ensureControl();
  await api.post('/api/v1/estop/release');
}));

$('take-control').addEventListener('click', () => act(() => api.takeControl(false)));
$('force-control').addEventListener('click', () => act(async () => {
  const holder = state?.control?.holder || 'another client';
  if (!window.confirm(`Take control away from ${holder}?`)) return;
  await api.takeControl(true);
}));
$('release-control').addEventListener('click', () => act(() => api.releaseControl()));

// ---- recording --------------------------------------------------------------------------------

function renderRecording() {
  const r = state?.recording;
  const el = $('recording'), btn = $('record');
  btn.hidden = !r?.available;
  el.dataset.active = String(!!r?.active);
  btn.textContent = r?.active ? 'Stop recording' : 'Record';
  const mb = (b) => `${((b ?? 0) / 1e6).toFixed(1)} MB`;
  el.textContent = !r?.available ? 'not available'
    : r.active ? `${r.name}: ${r.frames} frames, ${r.trajectories} trajectories, ${mb(r.bytes)}`
      : r.name ? `off (last: ${r.name}, ${r.frames} frames${r.ended ? `, ${r.ended}` : ''})` : 'off';
}

$('record').addEventListener('click', () => act(async () => {
  await ensureControl();
  await api.post(`/api/v1/recording/${state?.recording?.active ? 'stop' : 'start'}`);
}));

// ---- driving by hand ----------------------------------------------------------------------------

const drive = new DriveController({
  send: async (v) => {
    await ensureControl();
    return socket.command('drive', api.lease, v);
  },
  stop: () => (socket.isOpen ? socket.command('drive_stop', api.lease) : Promise.resolve()),
  limits: () => state?.drive?.limits ?? null,
  onRefused: (r) => say(`Driving refused: ${r.error || 'error'}${r.detail ? ': ' + r.detail : ''}`),
  onChange: (driving) => {
    document.body.dataset.driving = String(driving);
    for (const b of document.querySelectorAll('#drive-pad button')) b.classList.toggle('held', drive.held.has(b.dataset.drive));
  },
});

function renderDrive() {
  const d = state?.drive;
  $('driving').hidden = !d?.active;
  const el = $('drive-status');
  el.dataset.active = String(!!d?.active);
  const v = d?.velocity;
  el.textContent = d?.active ? `driving: ${fmt(v.vx)} m/s forward, ${fmt(v.vy)} m/s left, ${fmt(v.omega)} rad/s — navigation paused`
    : `not driving${d?.ended ? ` (last drive ended: ${d.ended})` : ''}`;
}

const typing = (ev) => ev.target instanceof HTMLInputElement && ev.target.type !== 'range';
document.addEventListener('keydown', (ev) => {
  const action = KEYMAP[ev.key.toLowerCase()];
  if (!action || watchOnly || typing(ev) || ev.ctrlKey || ev.metaKey || ev.altKey) return;
  ev.preventDefault();   // arrows would scroll the page
  if (!ev.repeat) drive.press(action);
});
document.addEventListener('keyup', (ev) => {
  const action = KEYMAP[ev.key.toLowerCase()];
  if (action) drive.release(action);
});
// a key released while the page is not looking would never be heard: stop instead
window.addEventListener('blur', () => drive.clear());
document.addEventListener('visibilitychange', () => { if (document.hidden) drive.clear(); });
socket.addEventListener('status', (ev) => { if (ev.detail.state !== 'open') drive.clear(); });
window.addEventListener('gamepadconnected', () => drive.gamepadConnected(1));
window.addEventListener('gamepaddisconnected', () => drive.gamepadConnected(-1));
for (const b of document.querySelectorAll('#drive-pad button')) {
  const action = b.dataset.drive;
  b.addEventListener('pointerdown', (ev) => { ev.preventDefault(); b.setPointerCapture?.(ev.pointerId); drive.press(action); });
  for (const end of ['pointerup', 'pointercancel', 'lostpointercapture']) b.addEventListener(end, () => drive.release(action));
  b.addEventListener('contextmenu', (ev) => ev.preventDefault());   // a long press on touch
}
$('drive-speed').addEventListener('input', (ev) => {
  drive.speed = Number(ev.target.value) / 100;
  $('drive-speed-value').textContent = `${ev.target.value} %`;
});

// ---- goals ------------------------------------------------------------------------------------

let goalsLoading = null, goalsAgain = null, goalsFetchedAt = -Infinity;
function refreshGoals() {
  // A load in flight may have been sent before the change the caller just made (a delete, an
  // upload): one more load after it, shared by every caller meanwhile, so the gallery never keeps
  // a deleted goal.
  if (goalsLoading) {
    goalsAgain ??= goalsLoading.then(() => { goalsAgain = null; return refreshGoals(); });
    return goalsAgain;
  }
  goalsFetchedAt = performance.now();
  goalsLoading = api.get('/api/v1/goals').then((g) => { goals = g; renderGallery(); scheduleDraw(); })
    .catch((e) => { if (e.status !== 401) say(errorText(e)); })
    .finally(() => { goalsLoading = null; });
  return goalsLoading;
}

async function objectUrl(path) {
  return URL.createObjectURL(await api.get(path, { as: 'blob' }));
}

function renderGallery() {
  const ul = $('gallery');
  const ids = new Set(goals.goals.map((g) => g.id));
  for (const [id, url] of thumbUrls) if (!ids.has(id)) { URL.revokeObjectURL(url); thumbUrls.delete(id); }
  ul.replaceChildren(...goals.goals.map((g) => {
    const li = document.createElement('li');
    li.dataset.goal = g.id;
    li.classList.toggle('active', g.id === goals.active);
    const pick = document.createElement('button');
    pick.className = 'thumb';
    pick.title = `activate ${g.id}`;
    const img = document.createElement('img');
    img.alt = `goal ${g.id}`;
    if (thumbUrls.has(g.id)) img.src = thumbUrls.get(g.id);
    else objectUrl(g.thumbnail_url).then((u) => { thumbUrls.set(g.id, u); img.src = u; }).catch(() => {});
    pick.append(img);
    pick.addEventListener('click', () => act(async () => {
      await ensureControl();
      await api.post(`/api/v1/goals/${encodeURIComponent(g.id)}/activate`);
      await refreshGoals();
    }));
    const del = document.createElement('button');
    del.className = 'delete';
    del.textContent = '✕';
    del.title = `delete ${g.id}`;
    del.setAttribute('aria-label', `delete goal ${g.id}`);
    del.addEventListener('click', () => act(async () => {
      if (g.id === goals.active && !window.confirm('This is the active goal: deleting it stops the robot. Delete?')) return;
      await ensureControl();
      await api.request('DELETE', `/api/v1/goals/${encodeURIComponent(g.id)}`, { control: true });
      await refreshGoals();
    }));
    const label = document.createElement('span');
    label.className = 'label';
    label.textContent = `${g.id} · ${g.source}${g.id === goals.active ? ' · active' : ''}`;
    li.append(pick, del, label);
    return li;
  }));
  renderGoalImage();
}

async function renderGoalImage() {
  const active = goals.goals.find((g) => g.id === goals.active);
  $('goal-caption').textContent = active ? `goal ${active.id} (${active.width}×${active.height})` : 'no goal';
  if ((active?.id ?? null) === goalImage.id) return;
  const old = goalImage.url;
  goalImage = { id: active?.id ?? null, url: null };
  if (active) {
    try {
      const url = await objectUrl(active.image_url);
      if (goalImage.id === active.id) { goalImage.url = url; $('goal-image').src = url; } else URL.revokeObjectURL(url);
    } catch { /* shown as no image */ }
  } else {
    $('goal-image').removeAttribute('src');
  }
  if (old) URL.revokeObjectURL(old);
}

async function uploadGoal(file) {
  if (!file) return;
  await act(async () => {
    await ensureControl();
    await api.post('/api/v1/goal', file, { contentType: file.type || 'application/octet-stream' });
    say(`Goal uploaded (${file.name || 'image'}).`, 'info', 3000);
    await refreshGoals();
  });
}

$('goal-file').addEventListener('change', (ev) => {
  const file = ev.target.files[0];
  ev.target.value = '';
  uploadGoal(file);
});
const drop = $('dropzone');
drop.addEventListener('dragover', (ev) => { ev.preventDefault(); drop.classList.add('over'); });
drop.addEventListener('dragleave', () => drop.classList.remove('over'));
drop.addEventListener('drop', (ev) => {
  ev.preventDefault();
  drop.classList.remove('over');
  uploadGoal(ev.dataTransfer.files[0]);
});
$('goal-sample').addEventListener('click', () => act(async () => {
  await ensureControl();
  await api.post('/api/v1/goal/sample');
  await refreshGoals();
}));
$('goal-from-camera').addEventListener('click', () => act(async () => {
  await ensureControl();
  await api.post('/api/v1/goal/from-camera');
  await refreshGoals();
}));

// ---- canvases ---------------------------------------------------------------------------------

/** Sizes a canvas's backing store to its CSS size × devicePixelRatio; returns the CSS size. */
function fitCanvas(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(canvas.clientWidth)), h = Math.max(1, Math.round(canvas.clientHeight));
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
  }
  const ctx = canvas.getContext('2d');
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  return { ctx, w, h };
}

let drawQueued = false;
function scheduleDraw() {
  if (drawQueued) return;
  drawQueued = true;
  requestAnimationFrame(() => {
    drawQueued = false;
    const map = $('topdown');
    const { ctx, w, h } = fitCanvas(map);
    const drawn = plan && plan.frame !== 'robot' ? plan : null;
    const place = goals.goals.find((g) => g.id === goals.active)?.place ?? null;
    drawTopDown(ctx, w, h, { pose: state?.pose ?? null, path: state?.path ?? [], plan: drawn, goalPlace: place,
      memory: state?.memory ?? null });
    map.dataset.places = String(state?.memory?.nodes?.length ?? 0);
    if (drawn) map.dataset.planIndex = String(drawn.index);
    const chart = fitCanvas($('energy-chart'));
    drawEnergyChart(chart.ctx, chart.w, chart.h, state?.energy_history ?? []);
  });
}
new ResizeObserver(scheduleDraw).observe($('topdown'));
window.addEventListener('resize', scheduleDraw);

// ---- start ------------------------------------------------------------------------------------

scheduleDraw();
connect();
