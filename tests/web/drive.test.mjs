// Unit tests of driving by hand in the UI (web/drive.js), no browser: node --test tests/web/drive.test.mjs
// (ctest: web.unit). The browser end-to-end test drives the real server (e2e.test.mjs).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { DriveController, DRIVE_PERIOD_MS, driveVector, driveVelocity, KEYMAP } from '../../web/drive.js';

const LIMITS = { max_forward_mps: 0.8, max_backward_mps: 0.3, max_lateral_mps: 0.3, max_yaw_rate_rps: 1.0 };
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

test('keys become one direction; opposite keys cancel; the gamepad has a dead zone', () => {
  assert.deepEqual(driveVector(new Set(['forward', 'turn_left'])), { forward: 1, side: 0, turn: 1 });
  assert.deepEqual(driveVector(new Set(['forward', 'back', 'right'])), { forward: 0, side: -1, turn: 0 });
  assert.deepEqual(driveVector(new Set(), { forward: -0.5, side: 0.1, turn: 0.9 }), { forward: 0.5, side: 0, turn: -0.9 });
  assert.equal(KEYMAP.w, 'forward'); assert.equal(KEYMAP.arrowleft, 'turn_left'); assert.equal(KEYMAP.a, 'left');
});

test('the velocity is the direction times the speed of the server\'s limits (backward its own)', () => {
  assert.deepEqual(driveVelocity({ forward: 1, side: 0, turn: -1 }, LIMITS, 0.5), { vx: 0.4, vy: 0, omega: -0.5 });
  assert.deepEqual(driveVelocity({ forward: -1, side: 1, turn: 0 }, LIMITS, 1), { vx: -0.3, vy: 0.3, omega: 0 });
  assert.deepEqual(driveVelocity({ forward: 1, side: 0, turn: 0 }, LIMITS, 7), { vx: 0.8, vy: 0, omega: 0 });  // speed ≤ 1
});

function recorder(reply = { ok: true }) {
  const log = [];
  const c = new DriveController({
    send: async (v) => { log.push(['drive', v]); return typeof reply === 'function' ? reply() : reply; },
    stop: async () => { log.push(['stop']); },
    limits: () => LIMITS,
  });
  return { c, log };
}

test('a held key sends at once and every period; its release stops at once', async () => {
  const { c, log } = recorder();
  c.press('forward');
  assert.equal(log.length, 1);
  assert.deepEqual(log[0], ['drive', { vx: 0.4, vy: 0, omega: 0 }]);
  await sleep(DRIVE_PERIOD_MS * 3.5);
  const sent = log.length;
  assert.ok(sent >= 3 && sent <= 5, `${sent} commands in 3.5 periods`);
  c.press('forward');   // a repeat press changes nothing
  c.release('forward');
  assert.deepEqual(log.at(-1), ['stop']);
  await sleep(DRIVE_PERIOD_MS * 2.5);
  assert.deepEqual(log.at(-1), ['stop'], 'nothing more after the stop');
  assert.equal(c.timer, null, 'the timer ends with the last input');
});

test('losing focus or the socket drops every input and stops; a refusal stops and is reported once', async () => {
  const { c, log } = recorder();
  c.press('forward'); c.press('turn_right');
  c.clear();
  assert.deepEqual(log.at(-1), ['stop']);
  assert.equal(c.held.size, 0);
  const refused = [];
  const r = new DriveController({
    send: async () => ({ ok: false, error: 'control held', detail: 'x holds it' }),
    stop: async () => { refused.push('stop'); },
    limits: () => LIMITS,
    onRefused: (reply) => refused.push(reply.error),
  });
  r.press('forward');
  await sleep(DRIVE_PERIOD_MS * 2.5);
  assert.deepEqual(refused, ['control held', 'stop']);
  assert.equal(r.timer, null);
});

test('nothing is sent before the server has said its limits', async () => {
  const log = [];
  const c = new DriveController({ send: async (v) => { log.push(v); return { ok: true }; }, stop: async () => {}, limits: () => null });
  c.press('forward');
  await sleep(DRIVE_PERIOD_MS * 1.5);
  assert.equal(log.length, 0);
  c.clear();
});
