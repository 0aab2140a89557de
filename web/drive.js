// Driving by hand (docs/api.md, "Driving by hand"): keys, the on-screen pad and a gamepad become
// one velocity, sent over the socket as a "drive" command every DRIVE_PERIOD_MS while any input is
// held. The server holds each command for its dead-man (teleop.deadman_s, 0.3 s): a command that
// stops coming stops the robot. Releasing everything sends "drive_stop" at once, as do a hidden tab,
// a window that loses focus and a socket that closes (the server stops a dropped driver itself).

export const DRIVE_PERIOD_MS = 100;
const GAMEPAD_DEADZONE = 0.15;

/** Key → action: W/S or ↑/↓ forward and back, A/D sideways, Q/E or ←/→ turn. */
export const KEYMAP = {
  w: 'forward', arrowup: 'forward', s: 'back', arrowdown: 'back',
  a: 'left', d: 'right',
  q: 'turn_left', arrowleft: 'turn_left', e: 'turn_right', arrowright: 'turn_right',
};

/** The direction of the held actions and a gamepad's sticks: {forward, side, turn}, each in [-1, 1]. */
export function driveVector(actions, pad = null) {
  const has = (a) => (actions.has(a) ? 1 : 0);
  let forward = has('forward') - has('back');
  let side = has('left') - has('right');
  let turn = has('turn_left') - has('turn_right');
  if (pad) {
    const dz = (v) => (Math.abs(v) < GAMEPAD_DEADZONE ? 0 : v);
    forward = forward || 0 - dz(pad.forward);   // stick up is negative (0 - x: never -0)
    side = side || 0 - dz(pad.side);
    turn = turn || 0 - dz(pad.turn);
  }
  const clip = (v) => Math.max(-1, Math.min(1, v));
  return { forward: clip(forward), side: clip(side), turn: clip(turn) };
}

/** m/s and rad/s: the direction scaled by `speed` (0..1) of the server's limits (state.drive.limits). */
export function driveVelocity(vec, limits, speed) {
  const s = Math.max(0, Math.min(1, speed));
  const fwd = vec.forward >= 0 ? limits.max_forward_mps : limits.max_backward_mps;
  return { vx: vec.forward * fwd * s, vy: vec.side * limits.max_lateral_mps * s, omega: vec.turn * limits.max_yaw_rate_rps * s };
}

const isZero = (v) => v.vx === 0 && v.vy === 0 && v.omega === 0;

/** The first connected gamepad's sticks (standard mapping: left stick moves, right stick x turns). */
function readGamepad() {
  const pads = typeof navigator !== 'undefined' && navigator.getGamepads ? navigator.getGamepads() : [];
  for (const g of pads) {
    if (g && g.connected && g.axes.length >= 3) {
      return { forward: g.axes[1], side: g.axes[0], turn: g.axes[2] };
    }
  }
  return null;
}

/**
 * Turns inputs into commands. `send(v)` sends one drive command and resolves to the reply;
 * `stop()` sends drive_stop; `limits()` returns state.drive.limits (or null before the first state);
 * `onRefused(reply)` hears a refused command (the inputs are dropped then: no stream of refusals);
 * `onChange(driving, v)` hears every change of what is being sent.
 */
export class DriveController {
  constructor({ send, stop, limits, onRefused = () => {}, onChange = () => {} }) {
    Object.assign(this, { send, stop, limits, onRefused, onChange });
    this.held = new Set();       // keys and pad buttons: actions
    this.speed = 0.5;
    this.driving = false;
    this.timer = null;
    this.gamepads = 0;
  }

  press(action) {
    if (this.held.has(action)) return;
    this.held.add(action);
    this._tick();
  }

  release(action) {
    if (!this.held.delete(action)) return;
    this._tick();
  }

  /** Drops every input and stops now (focus lost, tab hidden, socket closed, refused). */
  clear() {
    this.held.clear();
    if (this.driving) this._stop();
    this._schedule();
  }

  gamepadConnected(delta) {
    this.gamepads = Math.max(0, this.gamepads + delta);
    this._schedule();
  }

  _velocity() {
    const limits = this.limits();
    if (!limits) return { vx: 0, vy: 0, omega: 0 };
    return driveVelocity(driveVector(this.held, this.gamepads ? readGamepad() : null), limits, this.speed);
  }

  _tick() {
    const v = this._velocity();
    if (isZero(v)) {
      if (this.driving) this._stop();
    } else {
      this.driving = true;
      this.onChange(true, v);
      this.send(v).then((reply) => {
        if (reply && reply.ok === false) { this.onRefused(reply); this.clear(); }
      }, (e) => { this.onRefused({ ok: false, error: 'not sent', detail: e.message }); this.clear(); });
    }
    this._schedule();
  }

  _stop() {
    this.driving = false;
    this.onChange(false, { vx: 0, vy: 0, omega: 0 });
    this.stop().catch(() => {});   // the dead-man stops the robot anyway
  }

  /** A command every DRIVE_PERIOD_MS while driving or while a gamepad may start driving. */
  _schedule() {
    const want = this.driving || this.held.size > 0 || this.gamepads > 0;
    if (want && !this.timer) this.timer = setInterval(() => this._tick(), DRIVE_PERIOD_MS);
    if (!want && this.timer) { clearInterval(this.timer); this.timer = null; }
  }
}
