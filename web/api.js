// HTTP side of the UI: the token (URL fragment → localStorage → cookie), fetch with the bearer
// token, and the control lease (take, renew every lease/2, release). docs/api.md is the contract.

const TOKEN_KEY = 'relnwm_token';
const LEASE_KEY = 'relnwm_lease';   // sessionStorage: a reload of this tab keeps its lease

/** An answer that was not 2xx: the server's {"error", "detail"} and the status. */
export class ApiError extends Error {
  constructor(status, error, detail) {
    super(detail || error || `HTTP ${status}`);
    this.status = status;
    this.error = error || '';
    this.detail = detail || '';
  }
}

/** Reads the token from `#token=…` (and removes it from the address bar) or from localStorage. */
export function takeTokenFromLocation(loc = window.location, storage = window.localStorage) {
  const params = new URLSearchParams(loc.hash.replace(/^#/, ''));
  const fromHash = params.get('token');
  if (fromHash) {
    storage.setItem(TOKEN_KEY, fromHash);
    params.delete('token');
    const rest = params.toString();
    history.replaceState(null, '', loc.pathname + loc.search + (rest ? '#' + rest : ''));
    return fromHash;
  }
  return storage.getItem(TOKEN_KEY) || '';
}

export class Api extends EventTarget {
  constructor(token) {
    super();
    this.token = '';
    this.lease = sessionStorage.getItem(LEASE_KEY) || '';
    this.leaseS = 0;
    this.leaseSetAt = -Infinity;
    this.holderName = sessionStorage.getItem('relnwm_holder') ||
      'ui-' + Math.random().toString(36).slice(2, 6);
    sessionStorage.setItem('relnwm_holder', this.holderName);
    this.holder = sessionStorage.getItem('relnwm_holder_seen') || this.holderName;
    this.renewTimer = null;
    this.setToken(token);
  }

  /** Stores the token and sets the cookie the WebSocket upgrade authenticates with. */
  setToken(token) {
    this.token = token || '';
    if (this.token) {
      localStorage.setItem(TOKEN_KEY, this.token);
      document.cookie = `${TOKEN_KEY}=${encodeURIComponent(this.token)}; path=/; SameSite=Strict`;
    }
  }

  /** fetch with the token (and the lease when `control`); resolves to JSON, a Blob or null (204). */
  async request(method, path, { body, contentType, control = false, as = 'json' } = {}) {
    const headers = {};
    if (this.token) headers.Authorization = `Bearer ${this.token}`;
    if (control && this.lease) headers['X-Relnwm-Lease'] = this.lease;
    if (body !== undefined && !(body instanceof Blob) && typeof body !== 'string') {
      body = JSON.stringify(body);
      contentType = 'application/json';
    }
    if (contentType) headers['Content-Type'] = contentType;
    let res;
    try {
      res = await fetch(path, { method, headers, body, cache: 'no-store' });
    } catch (e) {
      throw new ApiError(0, 'network', `no answer from the server (${e.message})`);
    }
    if (res.status === 401) this.dispatchEvent(new Event('unauthorized'));
    if (!res.ok) {
      let error = '', detail = '';
      try { ({ error = '', detail = '' } = await res.json()); } catch { /* not JSON */ }
      throw new ApiError(res.status, error || res.statusText, detail);
    }
    if (res.status === 204) return null;
    return as === 'blob' ? res.blob() : res.json();
  }

  get(path, opts) { return this.request('GET', path, opts); }
  post(path, body, opts = {}) { return this.request('POST', path, { control: true, ...opts, body }); }

  // ---- the control lock ----------------------------------------------------------------------

  /** Takes the lock (force: takes it over from its holder). Starts renewing it. */
  async takeControl(force = false) {
    const body = { name: this.holderName };
    if (force) body.force = true;
    const r = await this.request('POST', '/api/v1/control', { body, control: false });
    this._setLease(r.lease, r.expires_in_s, r.holder);
    return r;
  }

  /** Renews the held lease; on 409 the lease is gone (taken over or expired). */
  async renew() {
    if (!this.lease) return;
    try {
      const r = await this.request('POST', '/api/v1/control', { body: { name: this.holderName }, control: true });
      this._setLease(r.lease || this.lease, r.expires_in_s, r.holder);
    } catch (e) {
      if (e.status === 409 || e.status === 400) this.dropLease(e.detail || 'the control lock was lost');
      else if (e.status !== 0) throw e;   // network: keep the lease, try again next tick
    }
  }

  async releaseControl() {
    if (!this.lease) return;
    try { await this.request('DELETE', '/api/v1/control', { control: true }); }
    finally { this.dropLease(''); }
  }

  _setLease(lease, expiresInS, holder) {
    const changed = lease !== this.lease;
    this.lease = lease;
    this.holder = holder || this.holderName;   // as the server names us in state.control.holder
    sessionStorage.setItem('relnwm_holder_seen', this.holder);
    this.leaseSetAt = performance.now();
    sessionStorage.setItem(LEASE_KEY, lease);
    if (expiresInS > 0 && (changed || !this.renewTimer || expiresInS > this.leaseS)) {
      // expires_in_s right after a grant or renewal is control.lease_s.
      this.leaseS = Math.max(this.leaseS, expiresInS);
      clearInterval(this.renewTimer);
      this.renewTimer = setInterval(() => this.renew().catch(() => {}), this.leaseS * 500);
    }
    this.dispatchEvent(new Event('lease'));
  }

  /** Forgets the lease (lost, expired or released); 'lease' event with the reason. */
  dropLease(why) {
    this.lease = '';
    sessionStorage.removeItem(LEASE_KEY);
    clearInterval(this.renewTimer);
    this.renewTimer = null;
    this.dispatchEvent(new CustomEvent('lease', { detail: why }));
  }
}
