// Browser end-to-end test of the operator UI against the real server (`relnwm serve`, sim mode):
// upload a goal, start, see camera frames and a plan, e-stop, phone-sized layout.
//   RELNWM_BINARY=build/relnwm node --test tests/web/e2e.test.mjs          (ctest: web.e2e)
// Screenshots go to $RELNWM_ARTIFACTS_DIR (default ./test-artifacts/web).
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { spawn, execFileSync } from 'node:child_process';
import fs from 'node:fs';
import net from 'node:net';
import os from 'node:os';
import path from 'node:path';
import readline from 'node:readline';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
const root = path.resolve(here, '../..');
const TOKEN = 'TESTTOKEN-0123456789';
const VIEW_TOKEN = 'VIEWTOKEN-0123456789';
const CHROMIUM = '/usr/bin/chromium';
const artifacts = path.resolve(process.env.RELNWM_ARTIFACTS_DIR || 'test-artifacts/web');

// The server's configuration for this test: the one place to adjust when its format changes.
function serverConfig(dir) {
  return {
    mode: 'sim',
    model: path.join(dir, 'model.safetensors'),
    encoder_weights: '',
    http: { static_dir: path.join(root, 'web') },
    // generous watchdogs: this tests the UI on a shared CI machine, not the navigator's real-time budget
    // a plan (120 samples) takes longer than the one step (0.25 s) it executes: the planner is behind
    navigator: { planner: { samples: 120, iterations: 1 }, execute_steps: 1, plan_timeout_s: 60, camera_timeout_s: 30,
      // the memory on, every view "recognised": it plans after the first look-around, and the places show
      odometry_timeout_s: 30, memory: { enabled: true, recognise_energy: 2 } },
    // 5 Hz camera (rendered and streamed): still ≥ the model's 4 Hz, and half the CPU of the default
    // 10 Hz, so a loaded 2-core machine keeps the history ring filled (a gap > 2.5 steps empties it)
    sim: { seed: 3, camera_hz: 5 },
    streams: { camera_hz: 5 },
    recorder: { dir: path.join(dir, 'recordings') },
  };
}
const MODEL_CONFIG = { encoder_id: 'dinov3_vits16_random_seed0' };

let chromium, WebSocket;
try {
  ({ chromium } = await import('playwright-core'));
  ({ WebSocket } = await import('ws'));
} catch (e) {
  throw new Error(`playwright-core or ws is not installed in tests/web/node_modules (${e.message}): ` +
    'run docker/install-deps.sh (or npm ci --prefix tests/web)');
}

/** Resolves when `check()` returns a truthy value; polls, never sleeps for a fixed time. */
async function until(what, check, { timeoutMs = 60000, everyMs = 100 } = {}) {
  const deadline = Date.now() + timeoutMs;
  let last;
  for (;;) {
    try { const v = await check(); if (v) return v; } catch (e) { last = e; }
    if (Date.now() > deadline) throw new Error(`timed out waiting for ${what}${last ? ` (last error: ${last.message})` : ''}`);
    await new Promise((r) => setTimeout(r, everyMs));
  }
}

let tmp, server, serverLog = '', baseUrl, browser;

function startServer() {
  tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'relnwm-web-e2e-'));
  const bin = process.env.RELNWM_BINARY;
  assert.ok(bin && fs.existsSync(bin), `RELNWM_BINARY must name the relnwm binary (got '${bin ?? ''}')`);
  fs.writeFileSync(path.join(tmp, 'model.json'), JSON.stringify(MODEL_CONFIG));
  execFileSync(bin, ['model', 'init', '--out', path.join(tmp, 'model.safetensors'), '--config', path.join(tmp, 'model.json')],
    { stdio: ['ignore', 'inherit', 'inherit'] });
  fs.writeFileSync(path.join(tmp, 'config.json'), JSON.stringify(serverConfig(tmp), null, 2));
  const cmd = bin;
  const args = ['serve', '--config', path.join(tmp, 'config.json'), '--port', '0', '--token', TOKEN, '--view-token', VIEW_TOKEN];
  server = spawn(cmd, args, { stdio: ['ignore', 'pipe', 'pipe'], env: { ...process.env, RELNWM_TOKEN: '' } });
  server.stderr.on('data', (d) => { serverLog += d; });
  return new Promise((resolve, reject) => {
    const lines = readline.createInterface({ input: server.stdout });
    const timer = setTimeout(() => reject(new Error(`the server did not say where it listens in 120 s\n${serverLog}`)), 120000);
    lines.on('line', (line) => {
      serverLog += line + '\n';
      const m = line.match(/listening on (http:\/\/127\.0\.0\.1:\d+)\//);
      if (m) { clearTimeout(timer); resolve(m[1]); }
    });
    server.on('exit', (code, sig) => { clearTimeout(timer); reject(new Error(`the server exited (${code ?? sig}) before listening\n${serverLog}`)); });
  });
}

async function stopServer() {
  if (!server || server.exitCode !== null || server.signalCode !== null) return;
  const exited = new Promise((r) => server.once('exit', r));
  server.kill('SIGTERM');
  const timer = setTimeout(() => server.kill('SIGKILL'), 10000);
  await exited;
  clearTimeout(timer);
}

/**
 * A slow link: a TCP proxy whose server-to-browser direction carries `bytesPerS` (what does not
 * fit yet waits in the server's socket buffer, as before a real bottleneck). Resolves to the server.
 */
function throttledProxy(targetUrl, bytesPerS) {
  const target = new URL(targetUrl);
  const proxy = net.createServer((browserSide) => {
    const serverSide = net.connect(Number(target.port), target.hostname);
    browserSide.pipe(serverSide);
    const queue = [];
    let queued = 0, last = Date.now(), budget = 0, timer = null;
    const pump = () => {
      timer = null;
      const now = Date.now();
      budget = Math.min(4096, budget + (bytesPerS * (now - last)) / 1000);
      last = now;
      while (queue.length && budget >= 1) {
        const n = Math.min(queue[0].length, Math.floor(budget));
        browserSide.write(queue[0].subarray(0, n));
        budget -= n;
        queued -= n;
        if (n === queue[0].length) queue.shift(); else queue[0] = queue[0].subarray(n);
      }
      if (queued < 16384) serverSide.resume();
      if (queue.length) timer = setTimeout(pump, 10);
    };
    serverSide.on('data', (d) => {
      queue.push(d);
      queued += d.length;
      if (queued >= 16384) serverSide.pause();
      if (!timer) timer = setTimeout(pump, 10);
    });
    const end = () => { browserSide.destroy(); serverSide.destroy(); };
    for (const s of [browserSide, serverSide]) { s.on('close', end); s.on('error', end); }
  });
  return new Promise((resolve) => proxy.listen(0, '127.0.0.1', () => resolve(proxy)));
}

/** GET/POST the API from node with the token. */
async function api(pathname, init = {}) {
  const res = await fetch(baseUrl + pathname, { ...init, headers: { Authorization: `Bearer ${TOKEN}`, ...(init.headers || {}) } });
  return res;
}

before(async () => {
  assert.ok(fs.existsSync(CHROMIUM), `${CHROMIUM} is missing (apt-get install chromium)`);
  fs.mkdirSync(artifacts, { recursive: true });
  baseUrl = await startServer();
  browser = await chromium.launch({
    executablePath: CHROMIUM,
    headless: true,
    args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync'],
  });
});

after(async () => {
  await browser?.close().catch(() => {});
  await stopServer();
  if (tmp) fs.rmSync(tmp, { recursive: true, force: true });
});

test('operator UI: goal, navigate, camera, plan, e-stop, phone layout', async (t) => {
  // A fresh user data dir: a new context (launch() already uses a temporary profile).
  const context = await browser.newContext({ viewport: { width: 1280, height: 900 } });
  const page = await context.newPage();
  const pageErrors = [];
  page.on('pageerror', (e) => pageErrors.push(e.message));
  page.on('console', (m) => {
    // (a probe of a revoked blob URL below fails to load on purpose)
    if (m.type() === 'error' && !m.location()?.url?.startsWith('blob:')) pageErrors.push(`console: ${m.text()}`);
  });
  const shot = (name) => page.screenshot({ path: path.join(artifacts, name), fullPage: false });
  try {
    await page.goto(`${baseUrl}/#token=${TOKEN}`);

    // The token leaves the address bar and lives in localStorage; the socket authenticates.
    await until('the connection badge to say connected', async () => (await page.getAttribute('#conn', 'data-state')) === 'open', { timeoutMs: 30000 });
    assert.equal(new URL(page.url()).hash, '');
    assert.equal(await page.evaluate(() => localStorage.getItem('relnwm_token')), TOKEN);
    assert.match(await page.evaluate(() => document.cookie), /relnwm_token=TESTTOKEN/);

    // The camera frame is served as JPEG once the first frame exists.
    const cam = await until('a camera frame at GET /api/v1/camera.jpg', async () => {
      const r = await api('/api/v1/camera.jpg');
      return r.status === 200 ? { type: r.headers.get('content-type'), bytes: Buffer.from(await r.arrayBuffer()) } : null;
    }, { timeoutMs: 60000 });
    assert.ok(cam.bytes.length > 100, 'a camera frame');
    // The goal: the PNG fixture from memory (not the current view, which the navigator could call
    // arrived at once).
    const goal = { name: 'room.png', mimeType: 'image/png', buffer: fs.readFileSync(path.join(root, 'tests/fixtures/room.png')) };
    await page.setInputFiles('#goal-file', goal);
    await until('the goal in the gallery, active', async () => (await page.locator('#gallery li.active').count()) === 1);
    const thumbOk = await until('the gallery thumbnail to load', () =>
      page.evaluate(() => document.querySelector('#gallery li.active img')?.naturalWidth > 0));
    assert.ok(thumbOk);

    // Start: the UI takes the control lock first (nobody holds it).
    await until('Start to be enabled', async () => !(await page.isDisabled('#start')));
    await page.click('#start');
    await until('mode navigating', async () => (await page.textContent('#mode')) === 'navigating', { timeoutMs: 30000 });
    // the navigator looks around first (navigator.scan_on_start), and the UI says so
    await until('the scan shown', async () => await page.isVisible('#phase') && (await page.textContent('#phase')) === 'looking around',
      { timeoutMs: 15000 });
    assert.equal((await (await api('/api/v1/state')).json()).control?.held, true, 'the UI took the lock to start');
    assert.equal(await page.getAttribute('#lock', 'data-held'), 'me');

    // Camera frames arrive as blob URLs that change, and decode.
    const firstSrc = await until('a camera image', () => page.evaluate(() => {
      const img = document.getElementById('camera');
      return img.src.startsWith('blob:') && img.naturalWidth > 0 ? img.src : null;
    }));
    await until('a newer camera image', () => page.evaluate((s) => {
      const img = document.getElementById('camera');
      return img.src !== s && img.src.startsWith('blob:');
    }, firstSrc));
    await until('the replaced frame\'s blob URL revoked', () => page.evaluate((u) => new Promise((resolve) => {
      const probe = new Image();   // (fetch would be refused by the page's CSP, connect-src 'self')
      probe.onload = () => resolve(false);
      probe.onerror = () => resolve(true);
      probe.src = u;
    }), firstSrc));

    // A plan drawn on the top-down canvas.
    const planIndex = await until('a plan drawn on the canvas', () => page.getAttribute('#topdown', 'data-plan-index'), { timeoutMs: 120000 });
    assert.ok(Number(planIndex) >= 1);
    // the memory's places on the same canvas (state.memory comes with the histories, once a second)
    const places = await until('the memory\'s places drawn', async () => Number(await page.getAttribute('#topdown', 'data-places')) || null,
      { timeoutMs: 15000 });
    assert.ok(places >= 1);
    await shot('plan.png');
    // ... slower than the steps it executes: the state and the UI say so
    await until('the state to say the planner is behind', async () =>
      (await (await api('/api/v1/state')).json()).realtime?.planner_behind === true, { timeoutMs: 60000 });
    await until('the planner-behind badge', () => page.isVisible('#behind'), { timeoutMs: 15000 });
    assert.match(await page.getAttribute('#behind', 'title'), /a plan takes \d+\.\d+ s/);

    // Pause and resume.
    await page.click('#pause');
    await until('mode paused', async () => (await page.textContent('#mode')) === 'paused', { timeoutMs: 15000 });
    await page.click('#resume');
    await until('mode navigating again', async () => (await page.textContent('#mode')) === 'navigating', { timeoutMs: 15000 });

    // E-stop: the mode becomes stopped and the stop latches, in the UI and at the API.
    await page.click('#estop');
    await until('mode stopped with e-stop latched', async () =>
      (await page.textContent('#mode')) === 'stopped' && await page.isVisible('#estop-latched'), { timeoutMs: 15000 });
    const st = await (await api('/api/v1/state')).json();
    assert.equal(st.mode, 'stopped');
    assert.equal(st.estop, true);
    await shot('estop.png');

    // Phone-sized screen: the e-stop is visible without scrolling.
    await page.setViewportSize({ width: 390, height: 844 });
    await page.evaluate(() => window.scrollTo(0, 0));
    const box = await page.locator('#estop').boundingBox();
    assert.ok(box, 'the e-stop button has a box');
    assert.ok(box.x >= 0 && box.y >= 0 && box.x + box.width <= 390 && box.y + box.height <= 844,
      `e-stop inside the 390x844 viewport: ${JSON.stringify(box)}`);
    assert.ok(box.height >= 44, 'the e-stop is a large touch target');
    await shot('phone.png');
    // Scrolled to the bottom it is still on screen (the bar is sticky).
    await page.evaluate(() => window.scrollTo(0, document.body.scrollHeight));
    const box2 = await page.locator('#estop').boundingBox();
    assert.ok(box2.y >= 0 && box2.y + box2.height <= 844, `e-stop on screen after scrolling: ${JSON.stringify(box2)}`);

    // Release the latch (needs control; the UI holds the lease).
    await page.evaluate(() => window.scrollTo(0, 0));
    await page.click('#estop-release');
    await until('the e-stop released', async () => (await (await api('/api/v1/state')).json()).estop === false, { timeoutMs: 15000 });
    await until('the latch badge hidden', async () => !(await page.isVisible('#estop-latched')));
    // The current view as a goal: a second, active gallery entry; click the first to activate it,
    // delete the second.
    await page.click('#goal-from-camera');
    await until('two goals, the new one active', async () => (await page.locator('#gallery li').count()) === 2 &&
      (await page.locator('#gallery li').nth(1).getAttribute('class')) === 'active');
    // the simulator renders a goal view of a free place
    assert.ok(await page.isVisible('#goal-sample'), 'the sample button in sim mode');
    await page.click('#goal-sample');
    const expected = 3;
    await until('a sampled goal, active', async () => (await page.locator('#gallery li').count()) === 3 &&
      (await page.locator('#gallery li').nth(2).getAttribute('class')) === 'active', { timeoutMs: 30000 });
    const g = await (await api('/api/v1/goals')).json();
    assert.equal(g.goals[2].source, 'sim');
    await page.locator('#gallery li').nth(0).locator('button.thumb').click();
    await until('the first goal active again', async () => (await page.locator('#gallery li').nth(0).getAttribute('class')) === 'active');
    for (let n = expected; n > 1; n--) {
      await page.locator('#gallery li').nth(1).locator('button.delete').click();
      await until(`${n - 1} goals left`, async () => (await page.locator('#gallery li').count()) === n - 1);
    }
    const goalsNow = await (await api('/api/v1/goals')).json();
    assert.equal(goalsNow.goals.length, 1);
    assert.equal(goalsNow.active, goalsNow.goals[0].id);

    await page.click('#release-control');
    await until('the lock released', async () => (await (await api('/api/v1/state')).json()).control?.held === false);

    assert.deepEqual(pageErrors, [], 'no errors in the page');
  } catch (e) {
    await shot('failure.png').catch(() => {});
    t.diagnostic(`server log:\n${serverLog.slice(-4000)}`);
    throw e;
  } finally {
    await context.close();
  }
});

test('without a token the UI asks for one; a wrong token is refused clearly', async () => {
  const context = await browser.newContext({ viewport: { width: 1000, height: 800 } });
  const page = await context.newPage();
  try {
    await page.goto(`${baseUrl}/`);
    await until('the token field', () => page.isVisible('#token-input'));
    await page.fill('#token-input', 'WRONG');
    await page.click('#token-form button');
    await until('a refused-token message', async () => (await page.getAttribute('#conn', 'data-state')) === 'unauthorized' &&
      /refused/.test(await page.textContent('#token-why')), { timeoutMs: 30000 });
    await page.fill('#token-input', TOKEN);
    await page.click('#token-form button');
    await until('connected with the right token', async () => (await page.getAttribute('#conn', 'data-state')) === 'open', { timeoutMs: 30000 });
  } finally {
    await context.close();
  }
});

test('control lock: a second operator forces the lock over (after a confirm); the first one sees it', async () => {
  const ctxA = await browser.newContext({ viewport: { width: 1000, height: 800 } });
  const ctxB = await browser.newContext({ viewport: { width: 1000, height: 800 } });
  try {
    const a = await ctxA.newPage(), b = await ctxB.newPage();
    for (const p of [a, b]) {
      await p.goto(`${baseUrl}/#token=${TOKEN}`);
      await until('connected', async () => (await p.getAttribute('#conn', 'data-state')) === 'open', { timeoutMs: 30000 });
    }
    // A may hold no lock yet, or a previous test's page may have held one that has since been released.
    await until('A to be able to take control', async () => !(await a.isDisabled('#take-control')) ||
      (await a.getAttribute('#lock', 'data-held')) === 'me', { timeoutMs: 30000 });
    if ((await a.getAttribute('#lock', 'data-held')) !== 'me') await a.click('#take-control');
    await until('A holds the lock', async () => (await a.getAttribute('#lock', 'data-held')) === 'me');
    await until('B sees it held', async () => (await b.getAttribute('#lock', 'data-held')) === 'other');

    // B: a dismissed confirm changes nothing, an accepted one takes the lock.
    b.once('dialog', (d) => d.dismiss());
    await b.click('#force-control');
    assert.equal(await a.getAttribute('#lock', 'data-held'), 'me');
    b.once('dialog', (d) => d.accept());
    await b.click('#force-control');
    await until('B holds the lock', async () => (await b.getAttribute('#lock', 'data-held')) === 'me');
    await until('A sees it taken over', async () => (await a.getAttribute('#lock', 'data-held')) === 'other' &&
      /taken over|lost/.test(await a.textContent('#message')), { timeoutMs: 20000 });
    // A no longer holds the lock, yet its e-stop works.
    await a.click('#estop');
    await until('the e-stop from the non-holder', async () => (await (await api('/api/v1/state')).json()).estop === true, { timeoutMs: 15000 });
    await b.click('#estop-release');
    await until('released by the holder', async () => (await (await api('/api/v1/state')).json()).estop === false, { timeoutMs: 15000 });
    await b.click('#release-control');
    await until('the lock free', async () => (await (await api('/api/v1/state')).json()).control.held === false);
  } finally {
    await ctxA.close();
    await ctxB.close();
  }
});

test('the socket reconnects after the link drops and authenticates again', async () => {
  const context = await browser.newContext({ viewport: { width: 1000, height: 800 } });
  try {
    const page = await context.newPage();
    const routes = [];   // one per socket the page opened; each forwards to the real server
    await page.routeWebSocket(/\/ws$/, (ws) => {
      const server = ws.connectToServer();
      const route = { ws, first: null };
      ws.onMessage((m) => { if (route.first === null) route.first = m; server.send(m); });
      routes.push(route);
    });
    await page.goto(`${baseUrl}/#token=${TOKEN}`);
    await until('connected', async () => (await page.getAttribute('#conn', 'data-state')) === 'open', { timeoutMs: 30000 });
    assert.deepEqual(JSON.parse(routes[0].first), { token: TOKEN });

    await routes[0].ws.close({ code: 4000, reason: 'test: link down' });
    await until('the badge to say reconnecting', async () => (await page.getAttribute('#conn', 'data-state')) !== 'open', { timeoutMs: 10000 });
    await until('connected again on a new socket', async () => routes.length >= 2 &&
      (await page.getAttribute('#conn', 'data-state')) === 'open', { timeoutMs: 30000 });
    assert.deepEqual(JSON.parse(routes[1].first), { token: TOKEN });
    // and the new socket delivers state again
    const t1 = Number(await page.getAttribute('body', 'data-state-time'));
    await until('a newer state over the new socket', async () => Number(await page.getAttribute('body', 'data-state-time')) > t1);
  } finally {
    await context.close();
  }
});

test('a refused goal upload shows the server\'s error detail', async (t) => {
  const context = await browser.newContext({ viewport: { width: 1000, height: 800 } });
  try {
    const page = await context.newPage();
    await page.goto(`${baseUrl}/#token=${TOKEN}`);
    await until('connected', async () => (await page.getAttribute('#conn', 'data-state')) === 'open', { timeoutMs: 30000 });
    await until('the lock free', async () => (await page.getAttribute('#lock', 'data-held')) === 'free', { timeoutMs: 30000 });
    // what the server says to this upload (nobody holds the lock, so no lease is needed)
    const r = await api('/api/v1/goal', { method: 'POST', body: 'not an image', headers: { 'Content-Type': 'text/plain' } });
    assert.equal(r.status, 400);
    const { detail } = await r.json();
    await page.setInputFiles('#goal-file', { name: 'notes.txt', mimeType: 'text/plain', buffer: Buffer.from('not an image') });
    const text = await until('an error message', async () => (await page.isVisible('#message')) &&
      /\(400\)/.test(await page.textContent('#message')) && page.textContent('#message'), { timeoutMs: 15000 });
    t.diagnostic(`upload error shown: ${text}`);
    assert.ok(text.includes(detail), `the message '${text}' carries the server's detail '${detail}'`);
    await page.click('#release-control');
    await until('the lock free again', async () => (await (await api('/api/v1/state')).json()).control?.held === false);
  } finally {
    await context.close();
  }
});

test('the /ws protocol from node (ws): token message, auth, state, an e-stop command and its reply', async () => {
  const ws = new WebSocket(baseUrl.replace('http', 'ws') + '/ws');
  const got = [];
  ws.on('message', (data, isBinary) => { if (!isBinary) got.push(JSON.parse(String(data))); });
  try {
    await new Promise((resolve, reject) => { ws.once('open', resolve); ws.once('error', reject); });
    ws.send(JSON.stringify({ token: TOKEN }));
    await until('auth ok', () => got.some((m) => m.type === 'auth' && m.ok === true), { timeoutMs: 10000 });
    await until('a state message', () => got.some((m) => m.type === 'state' && typeof m.mode === 'string'), { timeoutMs: 10000 });
    ws.send(JSON.stringify({ type: 'command', id: 7, op: 'estop' }));
    const reply = await until('the reply to command 7', () => got.find((m) => m.type === 'reply' && m.id === 7), { timeoutMs: 10000 });
    assert.equal(reply.ok, true, JSON.stringify(reply));
    if (reply.state) assert.equal(reply.state.estop, true);   // api.md promises the state; the estop reply may omit it
    // applied by the navigator right after the reply: poll
    await until('estop latched at GET /api/v1/state', async () => (await (await api('/api/v1/state')).json()).estop === true, { timeoutMs: 10000 });
    const rel = await api('/api/v1/estop/release', { method: 'POST' });
    assert.equal(rel.status, 200, await rel.text());
  } finally {
    ws.close();
  }
});

test('driving by hand: a held key drives and pauses navigation, its release stops at once; a hidden tab, a dropped socket and a silent link stop it; the Record button', async (t) => {
  const context = await browser.newContext({ viewport: { width: 1280, height: 900 } });
  const state = async () => (await api('/api/v1/state')).json();
  const wrap = (a) => Math.atan2(Math.sin(a), Math.cos(a));
  try {
    const page = await context.newPage();
    const routes = [];   // every socket of the page, through a proxy that can drop it or go silent
    await page.routeWebSocket(/\/ws$/, (ws) => {
      const server = ws.connectToServer();
      const route = { ws, server, forward: true };
      ws.onMessage((m) => { if (route.forward) server.send(m); });
      routes.push(route);
    });
    await page.goto(`${baseUrl}/#token=${TOKEN}`);
    await until('connected', async () => (await page.getAttribute('#conn', 'data-state')) === 'open', { timeoutMs: 30000 });
    await until('the lock free', async () => (await state()).control?.held === false, { timeoutMs: 30000 });
    // navigating toward a sampled goal
    const g = await api('/api/v1/goal/sample', { method: 'POST' });
    assert.equal(g.status, 201, await g.text());
    await until('a goal in the UI', async () => !(await page.isDisabled('#start')), { timeoutMs: 15000 });
    await page.click('#start');
    await until('navigating', async () => (await state()).mode === 'navigating', { timeoutMs: 30000 });

    // Q held: turning left on the spot, navigation paused visibly
    await page.keyboard.down('q');
    const s1 = await until('driving, navigation paused', async () => {
      const s = await state();
      return s.drive.active && s.mode === 'paused' && s.reason === 'paused: driving by hand' && s;
    }, { timeoutMs: 5000 });
    await until('the driving badge', async () => page.isVisible('#driving'), { timeoutMs: 5000 });
    const speed = s1.drive.limits.max_yaw_rate_rps * 0.5;   // the pad's default speed: 50 %
    await new Promise((r) => setTimeout(r, 600));           // at speed (2 rad/s² from rest)
    const a = await state();
    await new Promise((r) => setTimeout(r, 1500));
    const b = await state();
    const rate = wrap(b.pose.yaw - a.pose.yaw) / (b.time - a.time);
    t.diagnostic(`turning at ${rate.toFixed(3)} rad/s (commanded ${speed})`);
    assert.ok(Math.abs(rate - speed) < 0.15, `turns at ${rate} rad/s, commanded ${speed}`);
    assert.equal(b.plans, a.plans, 'no plan while driving');
    assert.equal(b.mode, 'paused');
    await page.screenshot({ path: path.join(artifacts, 'driving.png') });

    // released: the drive ends at once (the UI's drive_stop), the base brakes and stands
    const released = Date.now();
    await page.keyboard.up('q');
    const ended = await until('the drive ended', async () => { const s = await state(); return !s.drive.active && s; },
      { timeoutMs: 2000, everyMs: 20 });
    const endMs = Date.now() - released;
    t.diagnostic(`drive ended ${endMs} ms after the release: ${ended.drive.ended}`);
    assert.ok(endMs < 300, `ended ${endMs} ms after the release`);
    assert.equal(ended.drive.ended, 'stopped by the operator');
    const brakeS = speed / 2.0;   // the simulated base's yaw deceleration (sim robot: 2 rad/s²)
    await new Promise((r) => setTimeout(r, 1000 * brakeS + 100));
    const c = await state();
    await new Promise((r) => setTimeout(r, 300));
    const d = await state();
    assert.ok(Math.abs(wrap(d.pose.yaw - c.pose.yaw)) < 0.01, `standing ${brakeS + 0.1} s after the release`);
    assert.equal(d.mode, 'paused', 'navigation stays paused until the operator resumes');

    // the on-screen pad (a pointer held on a button, as a finger on a phone)
    await page.hover('#drive-pad [data-drive="turn_right"]');
    await page.mouse.down();
    const p = await until('driving from the pad', async () => { const s = await state(); return s.drive.active && s; }, { timeoutMs: 5000 });
    assert.ok(p.drive.velocity.omega < 0, `the right-turn button turns right (omega ${p.drive.velocity.omega})`);
    await page.mouse.up();
    await until('the pad released', async () => !(await state()).drive.active, { timeoutMs: 2000, everyMs: 20 });

    // a hidden tab stops it (the UI drops its keys: a release there would never be heard)
    await page.keyboard.down('e');
    await until('driving again', async () => (await state()).drive.active, { timeoutMs: 5000 });
    const hidden = Date.now();
    await page.evaluate(() => {
      Object.defineProperty(document, 'hidden', { value: true, configurable: true });
      document.dispatchEvent(new Event('visibilitychange'));
    });
    const h = await until('stopped by the hidden tab', async () => { const s = await state(); return !s.drive.active && s; },
      { timeoutMs: 2000, everyMs: 20 });
    assert.ok(Date.now() - hidden < 300);
    assert.equal(h.drive.ended, 'stopped by the operator');
    await page.keyboard.up('e');
    await page.evaluate(() => { delete document.hidden; });

    // navigation resumed: the drive is over; a key pauses it again
    await page.click('#resume');
    await until('navigating again', async () => (await state()).mode === 'navigating', { timeoutMs: 15000 });
    await page.keyboard.down('q');
    await until('paused again by driving', async () => { const s = await state(); return s.drive.active && s.mode === 'paused'; },
      { timeoutMs: 5000 });

    // the socket dropped under a held key: the server stops its driver
    const dropped = Date.now();
    await routes.at(-1).ws.close({ code: 4000, reason: 'test: link cut' });   // the page's side; the proxy closes the server's
    const x = await until("stopped by the dropped socket", async () => { const s = await state(); return !s.drive.active && s; },
      { timeoutMs: 2000, everyMs: 20 });
    t.diagnostic(`drive ended ${Date.now() - dropped} ms after the socket dropped: ${x.drive.ended}`);
    assert.equal(x.drive.ended, "the driver's connection closed");
    await page.keyboard.up('q');
    await until('connected again', async () => routes.length >= 2 && (await page.getAttribute('#conn', 'data-state')) === 'open',
      { timeoutMs: 30000 });

    // a silent link (commands stop arriving, the socket stays up): the dead-man stops it
    await page.keyboard.down('q');
    await until('driving over the new socket', async () => (await state()).drive.active, { timeoutMs: 5000 });
    const silent = Date.now();
    routes.at(-1).forward = false;
    const y = await until('stopped by the dead-man', async () => { const s = await state(); return !s.drive.active && s; },
      { timeoutMs: 2000, everyMs: 20 });
    const silentMs = Date.now() - silent;
    t.diagnostic(`dead-man after ${silentMs} ms of silence: ${y.drive.ended}`);
    assert.match(y.drive.ended, /dead-man/);
    // the hold from the last command, the navigator's 20 Hz tick, this test's 20 ms polls over HTTP
    assert.ok(silentMs < 1000 * y.drive.deadman_s + 400, `${silentMs} ms`);
    await page.keyboard.up('q');
    routes.at(-1).forward = true;
    // the Record button: a recording starts and stops (its dataset: tests/server/serve_test.cpp)
    await page.click('#record');
    await until('recording', async () => (await state()).recording.active, { timeoutMs: 10000 });
    await until('frames recorded', async () => (await state()).recording.frames >= 4, { timeoutMs: 15000 });
    assert.match(await page.textContent('#recording'), /rec-\d{8}-\d{6}.*frames/);
    await page.click('#record');
    await until('not recording', async () => !(await state()).recording.active, { timeoutMs: 10000 });

    const stop = await api('/api/v1/navigation/stop', { method: 'POST' });
    assert.ok(stop.status === 200 || stop.status === 409, await stop.text());
    await page.click('#release-control').catch(() => {});
  } finally {
    await context.close();
  }
});

test('a view token opens the UI watch-only: the camera and the state, the e-stop, and no control', async () => {
  const context = await browser.newContext({ viewport: { width: 1000, height: 800 } });
  try {
    const page = await context.newPage();
    await page.goto(`${baseUrl}/#token=${VIEW_TOKEN}`);
    await until('connected', async () => (await page.getAttribute('#conn', 'data-state')) === 'open', { timeoutMs: 30000 });
    await until('the watch-only badge', async () => page.isVisible('#watch-only'), { timeoutMs: 5000 });
    for (const sel of ['#start', '#take-control', '#drive-pad', '#dropzone', '#goal-from-camera'])
      assert.equal(await page.isVisible(sel), false, `${sel} is hidden for a viewer`);
    await until('camera frames', async () => Number(await page.getAttribute('#camera', 'data-frames')) >= 2, { timeoutMs: 30000 });
    // keys do not drive
    await page.keyboard.down('w');
    await new Promise((r) => setTimeout(r, 300));
    assert.equal((await (await api('/api/v1/state')).json()).drive.active, false);
    await page.keyboard.up('w');
    // the e-stop works for a viewer
    await page.click('#estop');
    await until('the viewer\'s e-stop', async () => (await (await api('/api/v1/state')).json()).estop === true, { timeoutMs: 15000 });
    const rel = await api('/api/v1/estop/release', { method: 'POST' });
    assert.equal(rel.status, 200, await rel.text());
    // and the API says 403 to the view token's control request
    const r = await fetch(baseUrl + '/api/v1/navigation/start', { method: 'POST', headers: { Authorization: `Bearer ${VIEW_TOKEN}` } });
    assert.equal(r.status, 403);
  } finally {
    await context.close();
  }
});

test('relnwm replay shows a recording in the UI: its camera, path and plans; no navigation or drive controls', async (t) => {
  // a recording of this test server's robot navigating (a few seconds)
  const g = await api('/api/v1/goal/sample', { method: 'POST' });
  assert.equal(g.status, 201, await g.text());
  const plans0 = (await (await api('/api/v1/state')).json()).plans;   // the earlier tests' plans
  const rec = await (await api('/api/v1/recording/start', { method: 'POST' })).json();
  assert.ok(rec.active, JSON.stringify(rec));
  assert.equal((await api('/api/v1/navigation/start', { method: 'POST' })).status, 200);
  await until('frames and a plan recorded', async () => {
    const s = await (await api('/api/v1/state')).json();
    return s.recording.frames >= 16 && s.plans > plans0;   // a plan after the look-around, in the recording
  }, { timeoutMs: 90000 });
  await api('/api/v1/recording/stop', { method: 'POST' });
  await api('/api/v1/navigation/stop', { method: 'POST' });
  // played back by a second server
  const replay = spawn(process.env.RELNWM_BINARY, ['replay', rec.path, '--config', path.join(tmp, 'config.json'), '--port', '0',
    '--token', TOKEN, '--speed', '2'], { stdio: ['ignore', 'pipe', 'pipe'], env: { ...process.env, RELNWM_TOKEN: '' } });
  let log = '';
  replay.stderr.on('data', (d) => { log += d; });
  const context = await browser.newContext({ viewport: { width: 1000, height: 800 } });
  try {
    const url = await new Promise((resolve, reject) => {
      const timer = setTimeout(() => reject(new Error(`replay did not listen in 60 s\n${log}`)), 60000);
      readline.createInterface({ input: replay.stdout }).on('line', (line) => {
        const m = line.match(/listening on (http:\/\/127\.0\.0\.1:\d+)\//);
        if (m) { clearTimeout(timer); resolve(m[1]); }
      });
      replay.on('exit', (code) => { clearTimeout(timer); reject(new Error(`replay exited (${code})\n${log}`)); });
    });
    const page = await context.newPage();
    await page.goto(`${url}/#token=${TOKEN}`);
    await until('connected to the replay', async () => (await page.getAttribute('#conn', 'data-state')) === 'open', { timeoutMs: 30000 });
    await until('the replayed camera', async () => Number(await page.getAttribute('#camera', 'data-frames')) >= 3, { timeoutMs: 30000 });
    await until('a replayed plan drawn', async () => (await page.getAttribute('#topdown', 'data-plan-index')) !== null, { timeoutMs: 60000 });
    assert.equal(await page.getAttribute('body', 'data-link'), 'replay');
    for (const sel of ['#start', '#drive-pad', '#record']) assert.equal(await page.isVisible(sel), false, `${sel} hidden in a replay`);
    assert.match(await page.textContent('#link'), /^replay ok/);
    await page.screenshot({ path: path.join(artifacts, 'replay.png') });
    const r = await fetch(`${url}/api/v1/navigation/start`, { method: 'POST', headers: { Authorization: `Bearer ${TOKEN}` } });
    assert.equal(r.status, 409);
    t.diagnostic(`replay refuses a start: ${(await r.json()).detail}`);
  } finally {
    await context.close();
    replay.kill('SIGTERM');
  }
});

test('a slow link: the UI says its frames are reduced and keeps them live; a direct viewer keeps the full ones', async () => {
  // 120 kbit/s: the camera at full quality alone needs more (5 Hz, about 4 kB a frame), and the state
  const proxy = await throttledProxy(baseUrl, 15000);
  const slowUrl = `http://127.0.0.1:${proxy.address().port}`;
  const context = await browser.newContext({ viewport: { width: 1000, height: 800 } });
  try {
    const slow = await context.newPage();
    const direct = await context.newPage();
    await slow.goto(`${slowUrl}/#token=${VIEW_TOKEN}`);
    await direct.goto(`${baseUrl}/#token=${VIEW_TOKEN}`);
    for (const p of [slow, direct])
      await until('connected', async () => (await p.getAttribute('#conn', 'data-state')) === 'open', { timeoutMs: 30000 });
    const level = async (p) => Number(await p.getAttribute('#camera-info', 'data-level'));
    await until('the slow page\'s reduced frames', async () => (await level(slow)) >= 1, { timeoutMs: 40000 });
    assert.match(await slow.textContent('#camera-info'), /reduced for this link \(quality \d+/);
    // live: the frame on screen is at most 1.5 s older than the server's clock (as the API says
    // it now, over the direct loopback), sampled while frames keep coming
    const framesBefore = Number(await slow.getAttribute('#camera', 'data-frames'));
    const ages = [];
    for (let i = 0; i < 10; ++i) {
      const stamp = Number(await slow.getAttribute('#camera', 'data-stamp'));
      const now = (await (await api('/api/v1/state')).json()).time;
      ages.push(now - stamp);
      await new Promise((r) => setTimeout(r, 300));
    }
    const framesAfter = Number(await slow.getAttribute('#camera', 'data-frames'));
    console.log(`slow link: frame ages ${ages.map((a) => a.toFixed(2)).join(' ')} s; ${framesAfter - framesBefore} frames in 3 s;`,
      await slow.textContent('#camera-info'));
    assert.ok(framesAfter - framesBefore >= 3, `the slow page's camera nearly stopped (${framesAfter - framesBefore} frames in 3 s)`);
    assert.ok(Math.max(...ages) <= 1.5, `the slow page's camera fell behind: ages ${ages}`);
    assert.equal(await level(direct), 0, 'the direct page was sent reduced frames');
    await slow.screenshot({ path: path.join(artifacts, 'slow-link.png') });
  } finally {
    await context.close();
    proxy.close();
  }
});
