// The energy-over-time chart: state.energy_history, [[time, energy], …], as a line on a canvas.
// Energy is 1 − cos(observation, goal): lower is closer to the goal.

/** The axes' ranges: time from the first to the last sample, energy from 0 to a rounded maximum. */
export function chartRanges(history) {
  if (!history || history.length === 0) return null;
  const t0 = history[0][0], t1 = history[history.length - 1][0];
  let eMax = 0;
  for (const [, e] of history) if (Number.isFinite(e)) eMax = Math.max(eMax, e);
  const top = eMax <= 0 ? 0.1 : Math.ceil(eMax * 1.1 * 20) / 20;   // steps of 0.05
  return { t0, t1: t1 > t0 ? t1 : t0 + 1, eMin: 0, eMax: top };
}

export function drawEnergyChart(ctx, width, height, history) {
  const css = getComputedStyle(ctx.canvas);
  const fg = css.getPropertyValue('--fg').trim() || '#ddd';
  const grid = css.getPropertyValue('--grid').trim() || 'rgba(128,128,128,0.25)';
  ctx.clearRect(0, 0, width, height);
  ctx.font = '11px system-ui, sans-serif';
  ctx.fillStyle = fg;
  const r = chartRanges(history);
  if (!r) { ctx.fillText('no energy yet (needs a goal and camera frames)', 8, height / 2); return; }

  const left = 36, right = 8, top = 8, bottom = 18;
  const x = (t) => left + (t - r.t0) / (r.t1 - r.t0) * (width - left - right);
  const y = (e) => top + (1 - (e - r.eMin) / (r.eMax - r.eMin)) * (height - top - bottom);

  ctx.strokeStyle = grid;
  ctx.lineWidth = 1;
  for (let i = 0; i <= 2; i++) {
    const e = r.eMin + (r.eMax - r.eMin) * i / 2;
    ctx.beginPath(); ctx.moveTo(left, Math.round(y(e)) + 0.5); ctx.lineTo(width - right, Math.round(y(e)) + 0.5); ctx.stroke();
    ctx.fillText(e.toFixed(2), 2, y(e) + 4);
  }
  ctx.fillText(`${(r.t1 - r.t0).toFixed(0)} s`, width - right - 30, height - 4);

  ctx.strokeStyle = '#2f8cff';
  ctx.lineWidth = 2;
  ctx.beginPath();
  history.forEach(([t, e], i) => { if (i === 0) ctx.moveTo(x(t), y(e)); else ctx.lineTo(x(t), y(e)); });
  ctx.stroke();
  const [tl, el] = history[history.length - 1];
  ctx.fillStyle = '#2f8cff';
  ctx.beginPath(); ctx.arc(x(tl), y(el), 3, 0, 2 * Math.PI); ctx.fill();
}
