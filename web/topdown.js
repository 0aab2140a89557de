// The top-down view: the odometry frame seen from above (x to the right, y up, metres), following
// the robot and fitting what matters (the plan, its candidates, the waypoints, the recent path).
// The geometry and colour helpers are pure and tested in tests/web/topdown.test.mjs.

/** Quantises a half-span (metres) up to a 1-2-5 ladder so the scale does not jitter. */
export function niceHalfSpan(m) {
  const steps = [1, 1.5, 2, 3, 5, 7.5];
  let decade = 10 ** Math.floor(Math.log10(Math.max(m, 1e-6)));
  for (;;) {
    for (const s of steps) if (s * decade >= m - 1e-9) return s * decade;
    decade *= 10;
  }
}

/**
 * The view: centred on the robot (or the first point), the scale (pixels per metre) chosen so every
 * point lies inside the canvas with a margin. `minHalfSpan` metres are always visible around the
 * centre. Returns {cx, cy, scale, width, height}.
 */
export function fitView(center, points, width, height, { minHalfSpan = 1.5, marginPx = 16 } = {}) {
  const c = center || points[0] || [0, 0];
  const usableX = Math.max(1, width / 2 - marginPx), usableY = Math.max(1, height / 2 - marginPx);
  const usable = Math.min(usableX, usableY);
  // scale = usable / half; each point needs |dx|·scale ≤ usableX and |dy|·scale ≤ usableY
  let half = minHalfSpan;
  for (const [x, y] of points) {
    if (!Number.isFinite(x) || !Number.isFinite(y)) continue;
    half = Math.max(half, Math.abs(x - c[0]) * usable / usableX, Math.abs(y - c[1]) * usable / usableY);
  }
  return { cx: c[0], cy: c[1], scale: usable / niceHalfSpan(half), width, height };
}

/** World (metres, odometry frame) → canvas pixels. */
export function worldToCanvas(view, x, y) {
  return [view.width / 2 + (x - view.cx) * view.scale, view.height / 2 - (y - view.cy) * view.scale];
}

/** Canvas pixels → world metres (the inverse of worldToCanvas). */
export function canvasToWorld(view, u, v) {
  return [view.cx + (u - view.width / 2) / view.scale, view.cy - (v - view.height / 2) / view.scale];
}

/** Grid spacing in metres: the smallest of 0.1, 0.2, 0.5, 1, 2, 5… that is ≥ minPx pixels. */
export function gridStep(scale, minPx = 40) {
  for (let decade = 0.1; ; decade *= 10) {
    for (const s of [1, 2, 5]) if (s * decade * scale >= minPx) return +(s * decade).toPrecision(3);
  }
}

/** Energy → colour: t = (e - lo) / (hi - lo) from green (low energy: good) over yellow to red. */
export function energyColor(e, lo, hi, alpha = 1) {
  let t = hi > lo ? (e - lo) / (hi - lo) : 0;
  t = Number.isFinite(t) ? Math.min(1, Math.max(0, t)) : 1;
  const hue = Math.round(120 * (1 - t));   // 120 green → 60 yellow → 0 red
  return `hsla(${hue}, 85%, 45%, ${alpha})`;
}

/**
 * The memory's drawing, pure: per place its centre, its lowest goal energy seen (null: none) and
 * its frontier stubs (from the centre `stub` metres along each open heading); the edges as point
 * pairs; the target's place and heading. Headings are bins of 2π/headings, bin 0 along +x.
 */
export function memoryShapes(memory, stub = 0.45) {
  if (!memory || !Array.isArray(memory.nodes)) return { places: [], edges: [], target: null };
  const byId = new Map(memory.nodes.map((n) => [n.id, n]));
  const step = 2 * Math.PI / (memory.headings || 4);
  const places = memory.nodes.map((n) => {
    const seen = (n.energy || []).filter((e) => Number.isFinite(e));
    const stubs = [];
    (n.frontier || []).forEach((open, b) => {
      if (open) stubs.push([[n.x, n.y], [n.x + stub * Math.cos(b * step), n.y + stub * Math.sin(b * step)]]);
    });
    return { id: n.id, x: n.x, y: n.y, energy: seen.length ? Math.min(...seen) : null, current: n.id === memory.current, stubs };
  });
  const edges = [];
  for (const [a, b] of memory.edges || []) {
    const p = byId.get(a), q = byId.get(b);
    if (p && q) edges.push([[p.x, p.y], [q.x, q.y]]);
  }
  let target = null;
  const t = memory.target, tn = t ? byId.get(t.node) : null;
  if (tn) target = { kind: t.kind, x: tn.x, y: tn.y, yaw: t.heading * step };
  return { places, edges, target };
}

/** min and max of the candidates' energies (finite ones), [0, 0] when there are none. */
export function energyRange(candidates) {
  let lo = Infinity, hi = -Infinity;
  for (const c of candidates || []) {
    if (Number.isFinite(c.energy)) { lo = Math.min(lo, c.energy); hi = Math.max(hi, c.energy); }
  }
  return lo <= hi ? [lo, hi] : [0, 0];
}

/** Every point the view should fit: a sim goal's place, the plan's poses, the waypoints, the memory's places and the last `pathTail` path points. */
export function scenePoints({ plan, path, goalPlace, memory }, pathTail = 200) {
  const pts = [];
  if (goalPlace) pts.push([goalPlace.x, goalPlace.y]);
  for (const n of memory?.nodes || []) pts.push([n.x, n.y]);
  if (plan && plan.frame !== 'robot') {
    for (const p of plan.trajectory || []) pts.push(p);
    for (const c of plan.candidates || []) for (const p of c.trajectory || []) pts.push(p);
    for (const w of plan.waypoints || []) pts.push([w.x, w.y]);
  }
  if (path) for (const p of path.slice(-pathTail)) pts.push(p);
  return pts;
}

// ---- drawing (canvas 2D context; not pure) ----------------------------------------------------

function polyline(ctx, view, poses) {
  ctx.beginPath();
  poses.forEach(([x, y], i) => {
    const [u, v] = worldToCanvas(view, x, y);
    if (i === 0) ctx.moveTo(u, v); else ctx.lineTo(u, v);
  });
  ctx.stroke();
}

/**
 * Draws the scene {pose, path, plan} on a 2D context of size (width, height) in CSS pixels.
 * A plan in the robot frame (POST /api/v1/plan) is not drawn here. Returns the view used.
 */
export function drawTopDown(ctx, width, height, { pose, path = [], plan = null, goalPlace = null, memory = null }) {
  const center = pose ? [pose.x, pose.y] : null;
  const view = fitView(center, scenePoints({ plan, path, goalPlace, memory }), width, height);
  const css = getComputedStyle(ctx.canvas);
  const fg = css.getPropertyValue('--fg').trim() || '#ddd';
  const grid = css.getPropertyValue('--grid').trim() || 'rgba(128,128,128,0.25)';

  ctx.clearRect(0, 0, width, height);

  // grid, with the odometry origin's axes a little stronger
  const step = gridStep(view.scale);
  const [x0, y1] = canvasToWorld(view, 0, 0);
  const [x1, y0] = canvasToWorld(view, width, height);
  ctx.lineWidth = 1;
  for (let gx = Math.ceil(x0 / step) * step; gx <= x1; gx += step) {
    const [u] = worldToCanvas(view, gx, 0);
    ctx.strokeStyle = Math.abs(gx) < step / 2 ? fg : grid;
    ctx.beginPath(); ctx.moveTo(Math.round(u) + 0.5, 0); ctx.lineTo(Math.round(u) + 0.5, height); ctx.stroke();
  }
  for (let gy = Math.ceil(y0 / step) * step; gy <= y1; gy += step) {
    const [, v] = worldToCanvas(view, 0, gy);
    ctx.strokeStyle = Math.abs(gy) < step / 2 ? fg : grid;
    ctx.beginPath(); ctx.moveTo(0, Math.round(v) + 0.5); ctx.lineTo(width, Math.round(v) + 0.5); ctx.stroke();
  }
  // scale bar label
  ctx.fillStyle = fg;
  ctx.font = '12px system-ui, sans-serif';
  ctx.fillText(`grid ${step} m`, 8, height - 8);

  if (plan && plan.frame !== 'robot') {
    const [lo, hi] = energyRange(plan.candidates);
    // worst first, so the best candidates lie on top
    const cands = [...(plan.candidates || [])].sort((a, b) => b.energy - a.energy);
    ctx.lineWidth = 1;
    for (const c of cands) {
      ctx.strokeStyle = energyColor(c.energy, lo, hi, 0.55);
      polyline(ctx, view, [[plan.origin?.x ?? c.trajectory[0]?.[0], plan.origin?.y ?? c.trajectory[0]?.[1]],
        ...c.trajectory]);
    }
    if (plan.trajectory?.length) {
      ctx.lineWidth = 3;
      ctx.strokeStyle = '#2f8cff';
      const start = plan.origin ? [[plan.origin.x, plan.origin.y]] : [];
      polyline(ctx, view, [...start, ...plan.trajectory]);
    }
    ctx.fillStyle = '#2f8cff';
    for (const w of plan.waypoints || []) {
      const [u, v] = worldToCanvas(view, w.x, w.y);
      ctx.beginPath(); ctx.arc(u, v, 4, 0, 2 * Math.PI); ctx.fill();
    }
  }

  if (goalPlace) {   // where a sim goal photo was taken: a ring with its heading
    const [u, v] = worldToCanvas(view, goalPlace.x, goalPlace.y);
    ctx.strokeStyle = '#2ea44f';
    ctx.lineWidth = 3;
    ctx.beginPath(); ctx.arc(u, v, 9, 0, 2 * Math.PI); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(u, v);
    ctx.lineTo(u + 16 * Math.cos(goalPlace.yaw), v - 16 * Math.sin(goalPlace.yaw)); ctx.stroke();
    ctx.fillStyle = '#2ea44f';
    ctx.fillText('goal', u + 12, v - 10);
  }

  if (path.length > 1) {
    ctx.lineWidth = 2;
    ctx.strokeStyle = fg;
    ctx.setLineDash([5, 4]);
    polyline(ctx, view, path);
    ctx.setLineDash([]);
  }

  // the memory (over the plan: its places stay visible): edges, places coloured by the lowest goal energy seen there, frontier stubs, the target
  const mem = memoryShapes(memory);
  ctx.lineWidth = 2;
  ctx.strokeStyle = grid;
  for (const [a, b] of mem.edges) polyline(ctx, view, [a, b]);
  ctx.setLineDash([3, 3]);
  ctx.strokeStyle = '#8a63d2';
  for (const p of mem.places) for (const s of p.stubs) polyline(ctx, view, s);
  ctx.setLineDash([]);
  for (const p of mem.places) {
    const [u, v] = worldToCanvas(view, p.x, p.y);
    ctx.fillStyle = p.energy === null ? grid : energyColor(p.energy, 0, 1, 0.9);
    ctx.strokeStyle = p.current ? fg : grid;
    ctx.lineWidth = p.current ? 2 : 1;
    ctx.beginPath(); ctx.arc(u, v, 5, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
  }
  if (mem.target) {
    const [u, v] = worldToCanvas(view, mem.target.x, mem.target.y);
    ctx.strokeStyle = mem.target.kind === 'goal' ? '#2ea44f' : '#8a63d2';
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.arc(u, v, 9, 0, 2 * Math.PI); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(u, v);
    ctx.lineTo(u + 18 * Math.cos(mem.target.yaw), v - 18 * Math.sin(mem.target.yaw)); ctx.stroke();
  }

  if (pose) {
    const [u, v] = worldToCanvas(view, pose.x, pose.y);
    const r = 11;
    const c = Math.cos(pose.yaw), s = -Math.sin(pose.yaw);   // canvas y points down
    ctx.fillStyle = '#ff9f1a';
    ctx.strokeStyle = '#000';
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    ctx.moveTo(u + c * r, v + s * r);
    ctx.lineTo(u - c * r * 0.7 - s * r * 0.6, v - s * r * 0.7 + c * r * 0.6);
    ctx.lineTo(u - c * r * 0.7 + s * r * 0.6, v - s * r * 0.7 - c * r * 0.6);
    ctx.closePath();
    ctx.fill(); ctx.stroke();
  }
  return view;
}
