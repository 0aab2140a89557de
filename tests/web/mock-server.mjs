// A stand-in for `relnwm serve` that follows docs/api.md closely enough to develop and test the UI
// without the C++ build: static files, token, control lock, goals, navigation modes, e-stop, and
// a /ws that streams state, plans and camera frames (the PNG fixture) of a robot driving a circle.
//   node tests/web/mock-server.mjs [--port 0] [--token T] [--static web/]
// Prints `serve: listening on http://127.0.0.1:PORT/` like the real server.
import http from 'node:http';
import fs from 'node:fs';
import path from 'node:path';
import crypto from 'node:crypto';
import { fileURLToPath } from 'node:url';
import { WebSocketServer } from 'ws';

const here = path.dirname(fileURLToPath(import.meta.url));
const arg = (name, dflt) => { const i = process.argv.indexOf(name); return i > 0 ? process.argv[i + 1] : dflt; };
const port = Number(arg('--port', '0'));
const token = arg('--token', 'TESTTOKEN');
const staticDir = path.resolve(arg('--static', path.join(here, '../../web')));
const frame = fs.readFileSync(path.join(here, '../fixtures/room.png'));
const LEASE_S = 15;
const TYPES = { html: 'text/html', js: 'text/javascript', css: 'text/css', png: 'image/png', svg: 'image/svg+xml', json: 'application/json', ico: 'image/x-icon' };

const t0 = Date.now();
const now = () => (Date.now() - t0) / 1000;
const nav = { mode: 'idle', estop: false, reason: '', pose: { x: 0, y: 0, yaw: 0 }, plans: 0, path: [[0, 0]], energy: [] };
const goals = [];
let active = null, nextGoal = 1, lock = null, plan = null;

class HttpErr extends Error { constructor(status, error, detail) { super(detail); this.status = status; this.error = error; } }

function state() {
  return { type: 'state', time: now(), mode: nav.mode, estop: nav.estop, reason: nav.reason, pose: nav.pose,
    goal: { id: active, energy: active ? nav.energy.at(-1)?.[1] ?? null : null },
    history_frames: 4, plans: nav.plans, timings: { plan_ms: 12, encode_ms: 3 },
    link: { kind: 'mock', ok: true, camera_age_s: 0.05, odometry_age_s: 0.02, collisions: 0 },
    control: lock && lock.expires > Date.now() ? { held: true, holder: lock.holder, expires_in_s: (lock.expires - Date.now()) / 1000 } : { held: false },
    energy_history: nav.energy.slice(-300), path: nav.path.slice(-2000) };
}

function checkLease(lease) {
  if (lock && lock.expires <= Date.now()) lock = null;
  if (lock && lease !== lock.lease) throw new HttpErr(409, 'control held', `held by ${lock.holder}`);
}

function command(op, lease) {
  if (op === 'estop') { nav.estop = true; nav.mode = 'stopped'; nav.reason = 'e-stop'; return state(); }
  if (op === 'ping') return state();
  checkLease(lease);
  const m = nav.mode;
  if (op === 'start') {
    if (!active) throw new HttpErr(409, 'refused', 'no goal');
    if (nav.estop) throw new HttpErr(409, 'refused', 'e-stop latched');
    if (m === 'navigating') throw new HttpErr(409, 'refused', 'already navigating');
    nav.mode = 'navigating'; nav.reason = 'operator start'; nav.path = [[nav.pose.x, nav.pose.y]];
  } else if (op === 'pause') {
    if (m !== 'navigating') throw new HttpErr(409, 'refused', `cannot pause in ${m}`);
    nav.mode = 'paused'; nav.reason = 'operator pause';
  } else if (op === 'resume') {
    if (m !== 'paused') throw new HttpErr(409, 'refused', `cannot resume in ${m}`);
    nav.mode = 'navigating'; nav.reason = 'operator resume';
  } else if (op === 'stop') { nav.mode = 'stopped'; nav.reason = 'operator stop'; }
  else if (op === 'release_estop') nav.estop = false;
  else throw new HttpErr(400, 'bad command', op);
  return state();
}

function goalJson(g) {
  return { id: g.id, source: g.source, format: g.format, width: 640, height: 480, created: g.created, active: g.id === active,
    thumbnail_url: `/api/v1/goals/${g.id}/thumbnail.jpg`, image_url: `/api/v1/goals/${g.id}/image.jpg` };
}

function addGoal(bytes, source, format, activate = true) {
  const g = { id: `g${nextGoal++}`, bytes, source, format, created: now() };
  goals.push(g);
  if (activate) { active = g.id; nav.energy = []; }
  return goalJson(g);
}

function readBody(req) {
  return new Promise((resolve) => { const parts = []; req.on('data', (d) => parts.push(d)); req.on('end', () => resolve(Buffer.concat(parts))); });
}

const server = http.createServer(async (req, res) => {
  const send = (status, body, type = 'application/json') => {
    res.writeHead(status, { 'Content-Type': type, 'X-Content-Type-Options': 'nosniff' });
    res.end(type === 'application/json' && body !== null ? JSON.stringify(body) : body ?? undefined);
  };
  try {
    const url = new URL(req.url, 'http://x');
    const p = url.pathname;
    if (!p.startsWith('/api/') && p !== '/metrics') {
      if (p === '/healthz') return send(200, { status: 'ok' });
      if (req.method !== 'GET' && req.method !== 'HEAD') throw new HttpErr(404, 'not found', p);
      const rel = p === '/' ? 'index.html' : decodeURIComponent(p).replace(/^\/+/, '');
      const file = path.join(staticDir, rel);
      const type = TYPES[path.extname(file).slice(1)];
      if (!file.startsWith(staticDir + path.sep) || !type || !fs.existsSync(file)) throw new HttpErr(404, 'not found', p);
      return send(200, fs.readFileSync(file), type);
    }
    if (req.headers.authorization !== `Bearer ${token}`) throw new HttpErr(401, 'unauthorized', 'missing or wrong token');
    const lease = req.headers['x-relnwm-lease'];
    const body = await readBody(req);
    const route = `${req.method} ${p}`;
    let m;
    if (route === 'GET /api/v1/state') return send(200, state());
    if (route === 'GET /api/v1/plan') { if (!plan) throw new HttpErr(503, 'no plan', 'no plan yet'); return send(200, plan); }
    if (route === 'GET /api/v1/camera.jpg') return send(200, frame, 'image/png');
    if (route === 'GET /api/v1/goals') return send(200, { goals: goals.map(goalJson), active });
    if ((m = p.match(/^\/api\/v1\/goals\/([^/]+)\/(thumbnail|image)\.jpg$/)) && req.method === 'GET') {
      const g = goals.find((x) => x.id === m[1]);
      if (!g) throw new HttpErr(404, 'not found', m[1]);
      return send(200, g.bytes, 'image/jpeg');
    }
    if (route === 'POST /api/v1/estop') return send(200, command('estop'));
    if (route === 'POST /api/v1/control') {
      const j = body.length ? JSON.parse(body) : {};
      if (lock && lock.expires <= Date.now()) lock = null;
      if (lock && lease !== lock.lease && !j.force) throw new HttpErr(409, 'control held', `held by ${lock.holder}`);
      if (!lock || lease !== lock.lease) lock = { lease: crypto.randomUUID(), holder: j.name || 'client' };
      lock.expires = Date.now() + LEASE_S * 1000;
      return send(200, { lease: lock.lease, holder: lock.holder, expires_in_s: LEASE_S });
    }
    checkLease(lease);
    if (route === 'DELETE /api/v1/control') { lock = null; return send(204, null); }
    if (route === 'POST /api/v1/goal') {
      const type = req.headers['content-type'] || '';
      if (!/^image\/(jpeg|png|webp)$/.test(type)) throw new HttpErr(400, 'bad image', `unsupported Content-Type '${type}'`);
      if (body.length > 10e6) throw new HttpErr(413, 'too large', 'goal image over 10 MB');
      return send(201, addGoal(body, 'upload', type.slice(6), url.searchParams.get('activate') !== 'false'));
    }
    if (route === 'POST /api/v1/goal/from-camera') return send(201, addGoal(frame, 'camera', 'camera'));
    if ((m = p.match(/^\/api\/v1\/goals\/([^/]+)(\/activate)?$/))) {
      const g = goals.find((x) => x.id === m[1]);
      if (!g) throw new HttpErr(404, 'not found', m[1]);
      if (m[2] && req.method === 'POST') { active = g.id; nav.energy = []; return send(200, goalJson(g)); }
      if (!m[2] && req.method === 'DELETE') {
        goals.splice(goals.indexOf(g), 1);
        if (active === g.id) { active = null; if (nav.mode === 'navigating') { nav.mode = 'stopped'; nav.reason = 'goal deleted'; } }
        return send(204, null);
      }
    }
    if ((m = p.match(/^\/api\/v1\/(navigation\/(start|pause|resume|stop)|estop\/release)$/)) && req.method === 'POST') {
      return send(200, command(m[2] || 'release_estop', lease));
    }
    throw new HttpErr(404, 'not found', p);
  } catch (e) {
    if (e instanceof HttpErr) return send(e.status, { error: e.error, detail: e.message });
    return send(400, { error: 'bad request', detail: String(e.message) });
  }
});

// ---- /ws --------------------------------------------------------------------------------------
const wss = new WebSocketServer({ noServer: true });
let clientId = 0;
server.on('upgrade', (req, sock, head) => {
  const cookie = /(?:^|;\s*)relnwm_token=([^;]*)/.exec(req.headers.cookie || '');
  wss.handleUpgrade(req, sock, head, (ws) => {
    ws.authed = false;
    const auth = () => { ws.authed = true; ws.send(JSON.stringify({ type: 'auth', ok: true, client: ++clientId })); };
    if (cookie && decodeURIComponent(cookie[1]) === token) auth();
    ws.on('message', (data, isBinary) => {
      let msg; try { msg = JSON.parse(String(data)); } catch { return ws.close(1008); }
      if (!ws.authed) { if (msg.token === token && !isBinary) auth(); else ws.close(1008); return; }
      if (msg.type !== 'command') return ws.send(JSON.stringify({ type: 'reply', id: msg.id ?? null, ok: false, error: 'bad message', detail: 'expected a command' }));
      try { ws.send(JSON.stringify({ type: 'reply', id: msg.id, ok: true, state: command(msg.op, msg.lease) })); }
      catch (e) { ws.send(JSON.stringify({ type: 'reply', id: msg.id, ok: false, error: e.error || 'error', detail: e.message })); }
    });
  });
});
const broadcast = (data) => { for (const ws of wss.clients) if (ws.authed && ws.readyState === 1) ws.send(data); };

// ---- the pretend robot: drives a circle while navigating ---------------------------------------
setInterval(() => {
  if (lock && lock.expires <= Date.now()) { lock = null; if (nav.mode === 'navigating') { nav.mode = 'stopped'; nav.reason = 'control lease expired'; } }
  if (nav.mode === 'navigating') {
    const p = nav.pose;
    p.yaw += 0.04; p.x += 0.05 * Math.cos(p.yaw); p.y += 0.05 * Math.sin(p.yaw);
    nav.path.push([p.x, p.y]);
  }
  if (active) nav.energy.push([now(), 0.3 * Math.exp(-nav.path.length / 100) + 0.02 * Math.random()]);
  broadcast(JSON.stringify(state()));
  broadcast(frame);
}, 200);
setInterval(() => {
  if (nav.mode !== 'navigating') return;
  const o = { ...nav.pose };
  const roll = (dyaw) => { const tr = []; let { x, y, yaw } = o; for (let i = 0; i < 8; i++) { yaw += dyaw; x += 0.1 * Math.cos(yaw); y += 0.1 * Math.sin(yaw); tr.push([x, y, yaw]); } return tr; };
  const candidates = Array.from({ length: 16 }, (_, i) => ({ energy: 0.1 + 0.02 * Math.abs(i - 5), trajectory: roll((i - 8) * 0.03) }));
  const best = candidates[5].trajectory;
  plan = { type: 'plan', index: ++nav.plans, time: now(), frame: 'odom', origin: o, energy: 0.1, trajectory: best,
    actions: best.map(() => [0.1, 0, -0.09]), candidates,
    waypoints: best.slice(0, 3).map(([x, y, yaw], i) => ({ t: now() + 0.25 * (i + 1), x, y, yaw })),
    timings: { plan_ms: 12, encode_ms: 3, rollout_ms: 9 } };
  broadcast(JSON.stringify(plan));
}, 1000);

server.listen(port, '127.0.0.1', () => {
  console.log(`serve: listening on http://127.0.0.1:${server.address().port}/`);
});
for (const sig of ['SIGTERM', 'SIGINT']) process.on(sig, () => process.exit(0));
