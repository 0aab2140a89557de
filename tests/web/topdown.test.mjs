// Unit tests of the UI's pure helpers (no browser): node --test tests/web/topdown.test.mjs (ctest: web.unit)
import { test } from 'node:test';
import assert from 'node:assert/strict';
import {
  niceHalfSpan, fitView, worldToCanvas, canvasToWorld, gridStep, energyColor, energyRange, scenePoints, memoryShapes,
} from '../../web/topdown.js';
import { chartRanges } from '../../web/chart.js';
import { backoffMs, jpegComment } from '../../web/ws.js';

const close = (a, b, eps = 1e-9) => assert.ok(Math.abs(a - b) <= eps, `${a} ≈ ${b}`);

test('world → canvas: the centre maps to the middle, x right, y up, and back', () => {
  const view = { cx: 2, cy: -1, scale: 50, width: 400, height: 300 };
  assert.deepEqual(worldToCanvas(view, 2, -1), [200, 150]);
  assert.deepEqual(worldToCanvas(view, 3, -1), [250, 150]);   // +1 m in x: 50 px right
  assert.deepEqual(worldToCanvas(view, 2, 0), [200, 100]);    // +1 m in y: 50 px up
  for (const [x, y] of [[0, 0], [-3.2, 7.5], [2, -1]]) {
    const [u, v] = worldToCanvas(view, x, y);
    const [x2, y2] = canvasToWorld(view, u, v);
    close(x2, x); close(y2, y);
  }
});

test('fitView follows the robot and keeps every point inside the canvas', () => {
  const robot = [10, 5];
  const pts = [[13, 5], [10, 1], [8, 6], [12.5, 7]];
  for (const [w, h] of [[400, 400], [800, 300], [300, 800]]) {
    const view = fitView(robot, pts, w, h, { marginPx: 10 });
    assert.deepEqual([view.cx, view.cy], robot);
    for (const [x, y] of pts) {
      const [u, v] = worldToCanvas(view, x, y);
      assert.ok(u >= 10 - 1e-6 && u <= w - 10 + 1e-6 && v >= 10 - 1e-6 && v <= h - 10 + 1e-6, `${x},${y} → ${u},${v} in ${w}x${h}`);
    }
  }
});

test('fitView shows at least minHalfSpan metres and ignores non-finite points', () => {
  const view = fitView([0, 0], [[0.1, 0], [NaN, 1e9]], 316, 316, { minHalfSpan: 1.5, marginPx: 8 });
  close(view.scale, 150 / 1.5);   // (316/2 − 8) px for 1.5 m
  const none = fitView(null, [], 100, 100);
  assert.deepEqual([none.cx, none.cy], [0, 0]);
});

test('niceHalfSpan rounds up to 1, 1.5, 2, 3, 5, 7.5 × 10^k', () => {
  assert.equal(niceHalfSpan(1.5), 1.5);
  assert.equal(niceHalfSpan(1.6), 2);
  assert.equal(niceHalfSpan(4), 5);
  assert.equal(niceHalfSpan(8), 10);
  close(niceHalfSpan(0.12), 0.15);
});

test('gridStep: 1-2-5 metres, at least minPx apart', () => {
  assert.equal(gridStep(100, 40), 0.5);   // 0.5 m = 50 px
  assert.equal(gridStep(400, 40), 0.1);
  assert.equal(gridStep(10, 40), 5);
  assert.equal(gridStep(1, 40), 50);
});

test('energyColor: low energy green, high red, middle yellow; clamps', () => {
  assert.equal(energyColor(0.1, 0.1, 0.5), 'hsla(120, 85%, 45%, 1)');
  assert.equal(energyColor(0.5, 0.1, 0.5), 'hsla(0, 85%, 45%, 1)');
  assert.equal(energyColor(0.3, 0.1, 0.5, 0.5), 'hsla(60, 85%, 45%, 0.5)');
  assert.equal(energyColor(9, 0.1, 0.5), 'hsla(0, 85%, 45%, 1)');
  assert.equal(energyColor(-9, 0.1, 0.5), 'hsla(120, 85%, 45%, 1)');
  assert.equal(energyColor(0.2, 0.2, 0.2), 'hsla(120, 85%, 45%, 1)');   // all equal: green
  assert.equal(energyColor(NaN, 0, 1), 'hsla(0, 85%, 45%, 1)');
});

test('energyRange over the candidates', () => {
  assert.deepEqual(energyRange([{ energy: 0.3 }, { energy: 0.1 }, { energy: NaN }, { energy: 0.7 }]), [0.1, 0.7]);
  assert.deepEqual(energyRange([]), [0, 0]);
  assert.deepEqual(energyRange(undefined), [0, 0]);
});

test('scenePoints: odometry-frame plans and the path tail; robot-frame plans are not drawn', () => {
  const plan = { frame: 'odom', trajectory: [[1, 2, 0]], candidates: [{ energy: 1, trajectory: [[3, 4, 0]] }], waypoints: [{ x: 5, y: 6 }] };
  const path = Array.from({ length: 300 }, (_, i) => [i, 0]);
  const pts = scenePoints({ plan, path }, 10);
  assert.equal(pts.length, 3 + 10);
  assert.deepEqual(pts.slice(0, 3).map((p) => [p[0], p[1]]), [[1, 2], [3, 4], [5, 6]]);
  assert.equal(scenePoints({ plan: { ...plan, frame: 'robot' }, path: [] }).length, 0);
  assert.deepEqual(scenePoints({ plan: null, path: [], goalPlace: { x: 7, y: 8, yaw: 0 } }), [[7, 8]]);
});

test('memoryShapes: places by their lowest energy, frontier stubs along open headings, edges, the target', () => {
  const memory = {
    headings: 4, current: 1,
    nodes: [{ id: 0, x: 0, y: 0, energy: [0.6, null, 0.3, null], frontier: [false, true, false, false] },
            { id: 1, x: 1, y: 0, energy: [null, null, null, null], frontier: [true, false, false, true] }],
    edges: [[0, 1], [0, 7]],
    target: { kind: 'frontier', node: 1, heading: 3 },
  };
  const m = memoryShapes(memory, 0.5);
  assert.equal(m.places.length, 2);
  close(m.places[0].energy, 0.3);
  assert.equal(m.places[1].energy, null);
  assert.equal(m.places[1].current, true);
  assert.equal(m.places[0].stubs.length, 1);
  close(m.places[0].stubs[0][1][0], 0);      // heading 1: +y
  close(m.places[0].stubs[0][1][1], 0.5);
  close(m.places[1].stubs[1][1][1], -0.5);   // heading 3: -y
  assert.deepEqual(m.edges, [[[0, 0], [1, 0]]]);   // the edge to an unknown place is left out
  close(m.target.yaw, 1.5 * Math.PI);
  assert.equal(m.target.kind, 'frontier');
  assert.deepEqual(memoryShapes(null), { places: [], edges: [], target: null });
  assert.deepEqual(scenePoints({ plan: null, path: [], memory }), [[0, 0], [1, 0]]);
});

test('chartRanges and reconnect backoff', () => {
  assert.equal(chartRanges([]), null);
  assert.deepEqual(chartRanges([[10, 0.2], [20, 0.4]]), { t0: 10, t1: 20, eMin: 0, eMax: 0.45 });
  assert.deepEqual(chartRanges([[5, 0]]), { t0: 5, t1: 6, eMin: 0, eMax: 0.1 });
  const mid = () => 0.5;   // no jitter
  assert.deepEqual([0, 1, 2, 3, 4, 5, 10].map((n) => backoffMs(n, mid)), [500, 1000, 2000, 4000, 8000, 10000, 10000]);
  assert.equal(backoffMs(0, () => 0), 400);
  assert.equal(backoffMs(0, () => 1), 600);
});

test('a camera frame\'s COM segment is read after the JFIF header; anything else is no comment', () => {
  const text = '{"seq":3,"level":1}';
  const com = [0xff, 0xfe, 0, text.length + 2, ...new TextEncoder().encode(text)];
  const jfif = [0xff, 0xe0, 0, 4, 0x4a, 0x46];
  const jpeg = new Uint8Array([0xff, 0xd8, ...jfif, ...com, 0xff, 0xda, 0, 2]);
  assert.equal(jpegComment(jpeg), text);
  assert.equal(jpegComment(new Uint8Array([0xff, 0xd8, ...jfif, 0xff, 0xda, 0, 2, ...com])), null);  // after the scan: image data
  assert.equal(jpegComment(jpeg.subarray(0, 12)), null);  // cut
  assert.equal(jpegComment(new Uint8Array([0x89, 0x50, 0x4e, 0x47])), null);
});
