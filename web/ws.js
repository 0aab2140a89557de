// The WebSocket /ws: authenticates (cookie at the upgrade and {"token"} as the first message),
// delivers camera frames (binary JPEG) and state/plan JSON, sends commands and matches replies,
// and reconnects with exponential backoff when the link drops or goes silent.

const BACKOFF_MIN_MS = 500;
const BACKOFF_MAX_MS = 10000;
const SILENT_MS = 6000;       // state arrives at ≥ 1 Hz; this long without any message: reconnect
const COMMAND_TIMEOUT_MS = 5000;

/** Delay before reconnect attempt `n` (0-based): 0.5 s doubling, at most 10 s, ±20 % jitter. */
export function backoffMs(n, rand = Math.random) {
  const base = Math.min(BACKOFF_MAX_MS, BACKOFF_MIN_MS * 2 ** n);
  return Math.round(base * (0.8 + 0.4 * rand()));
}

/**
 * The first COM segment of a JPEG (bytes: Uint8Array) as text, or null: the server's camera frames
 * carry {"seq", "t", "quality", "width", "height", "level"} there (docs/api.md, "Slow links").
 */
export function jpegComment(bytes) {
  if (bytes.length < 4 || bytes[0] !== 0xff || bytes[1] !== 0xd8) return null;
  for (let i = 2; i + 4 <= bytes.length && bytes[i] === 0xff;) {
    const marker = bytes[i + 1], len = (bytes[i + 2] << 8) | bytes[i + 3];
    if (marker === 0xda || len < 2 || i + 2 + len > bytes.length) return null;
    if (marker === 0xfe) return new TextDecoder().decode(bytes.subarray(i + 4, i + 2 + len));
    i += 2 + len;
  }
  return null;
}

/**
 * Events: 'status' (detail: {state: 'connecting'|'open'|'reconnecting'|'unauthorized', inMs?}),
 * 'camera' (detail: Blob), 'state', 'plan' (detail: the object).
 */
export class Socket extends EventTarget {
  constructor(getToken) {
    super();
    this.getToken = getToken;
    this.ws = null;
    this.authed = false;
    this.attempt = 0;
    this.nextId = 1;
    this.pending = new Map();
    this.lastMessageAt = 0;
    this.reconnectTimer = null;
    this.watchdog = setInterval(() => this._checkSilence(), 1000);
  }

  get isOpen() { return !!this.ws && this.ws.readyState === WebSocket.OPEN && this.authed; }

  connect() {
    clearTimeout(this.reconnectTimer);
    if (this.ws) { this._detach(); }
    const url = `${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/ws`;
    this._status('connecting');
    const ws = new WebSocket(url);
    ws.binaryType = 'blob';
    this.ws = ws;
    this.authed = false;
    ws.onopen = () => {
      this.lastMessageAt = performance.now();
      ws.send(JSON.stringify({ token: this.getToken() }));
    };
    ws.onmessage = (ev) => this._onMessage(ev);
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      this._failPending('the connection closed');
      this.ws = null;
      this.authed = false;
      // 1008: policy (a wrong token). The server also answers a wrong cookie with 401 at the upgrade,
      // which the browser reports as 1006 before open; app.js checks the token over HTTP then.
      if (ev.code === 1008) { this._status('unauthorized'); return; }
      this._scheduleReconnect();
    };
  }

  /** Stops reconnecting (no token, or it was rejected). */
  close() {
    clearTimeout(this.reconnectTimer);
    if (this.ws) this._detach();
    this.ws = null;
  }

  /** Sends a command (with `fields`, e.g. a drive's velocity); resolves with the reply ({ok, state}
   *  or {ok:false, error, detail}). */
  command(op, lease, fields = {}) {
    if (!this.isOpen) return Promise.reject(new Error('not connected'));
    const id = this.nextId++;
    const msg = { ...fields, type: 'command', id, op };
    if (lease) msg.lease = lease;
    return new Promise((resolve, reject) => {
      const timer = setTimeout(() => { this.pending.delete(id); reject(new Error('no reply')); },
        COMMAND_TIMEOUT_MS);
      this.pending.set(id, { resolve, reject, timer });
      this.ws.send(JSON.stringify(msg));
    });
  }

  _onMessage(ev) {
    this.lastMessageAt = performance.now();
    if (typeof ev.data !== 'string') {
      this.dispatchEvent(new CustomEvent('camera', { detail: ev.data }));
      return;
    }
    let msg;
    try { msg = JSON.parse(ev.data); } catch { return; }
    switch (msg.type) {
      case 'auth':
        if (msg.ok) {
          this.authed = true;
          this.attempt = 0;
          this.scope = msg.scope || 'control';
          this._status('open', { client: msg.client, scope: this.scope });
        }
        break;
      case 'state':
      case 'plan':
        this.dispatchEvent(new CustomEvent(msg.type, { detail: msg }));
        break;
      case 'reply': {
        const p = this.pending.get(msg.id);
        if (!p) break;   // e.g. the answer to {"token"} when the cookie had already authenticated
        this.pending.delete(msg.id);
        clearTimeout(p.timer);
        p.resolve(msg);
        break;
      }
    }
  }

  _checkSilence() {
    if (this.ws && this.ws.readyState === WebSocket.OPEN &&
        performance.now() - this.lastMessageAt > SILENT_MS) {
      this._detach();
      this.ws = null;
      this._failPending('the connection went silent');
      this._scheduleReconnect();
    }
  }

  _scheduleReconnect() {
    const inMs = backoffMs(this.attempt++);
    this._status('reconnecting', { inMs });
    clearTimeout(this.reconnectTimer);
    this.reconnectTimer = setTimeout(() => this.connect(), inMs);
  }

  _detach() {
    const ws = this.ws;
    ws.onopen = ws.onmessage = ws.onclose = ws.onerror = null;
    try { ws.close(); } catch { /* already closed */ }
    this.authed = false;
  }

  _failPending(why) {
    for (const [, p] of this.pending) { clearTimeout(p.timer); p.reject(new Error(why)); }
    this.pending.clear();
  }

  _status(state, extra = {}) {
    this.dispatchEvent(new CustomEvent('status', { detail: { state, ...extra } }));
  }
}
