// Greedy label placement for the map: each label goes to the first of a list of candidate
// positions around its point (right, left, above, below, the four diagonals; then the
// same one and two label heights further out) whose box overlaps no label placed before
// it; a label that fits nowhere is hidden (its element keeps its tooltip). Marker boxes
// (task squares) are avoided when possible: a candidate that only overlaps a marker is
// kept as a fallback. Boxes are axis-aligned in SVG user units; a uniform grid makes
// each check look at the few boxes nearby only.

const RINGS = [0, 1.1, 2.3]; // extra distance from the point, in label heights
// [x, y] directions: which side of the point the box goes (-1 left/above, 1 right/below).
const SIDES = [[1, 0], [-1, 0], [0, -1], [0, 1], [1, -1], [1, 1], [-1, -1], [-1, 1]];
const DIAG = Math.SQRT1_2;
// Text boxes as the browser measures them (DejaVu Sans: ascent .93 em, descent .24 em).
export const ASCENT = 0.93;
export const LINE = 1.17;

export function overlaps(a, b, gap = 0) {
  return a.x0 < b.x1 + gap && b.x0 < a.x1 + gap && a.y0 < b.y1 + gap && b.y0 < a.y1 + gap;
}

export class BoxIndex {
  constructor(cell) {
    this.cell = Math.max(cell, 1e-6);
    this.grid = new Map();
  }

  *cells(b) {
    const c = this.cell;
    for (let i = Math.floor(b.x0 / c); i <= Math.floor(b.x1 / c); i++) {
      for (let j = Math.floor(b.y0 / c); j <= Math.floor(b.y1 / c); j++) yield `${i},${j}`;
    }
  }

  add(b) {
    for (const k of this.cells(b)) {
      const list = this.grid.get(k);
      if (list) list.push(b);
      else this.grid.set(k, [b]);
    }
  }

  hits(b, gap = 0) {
    const grown = { x0: b.x0 - gap, y0: b.y0 - gap, x1: b.x1 + gap, y1: b.y1 + gap };
    for (const k of this.cells(grown)) {
      const list = this.grid.get(k);
      if (!list) continue;
      for (const o of list) if (overlaps(b, o, gap)) return true;
    }
    return false;
  }
}

/**
 * The candidate boxes of a w x h label around point (px, py) whose marker reaches r from
 * it: [{box, ring}], nearest first.
 */
export function candidates(px, py, r, w, h) {
  const out = [];
  for (let ring = 0; ring < RINGS.length; ring++) {
    const d = r + RINGS[ring] * h;
    for (const [sx, sy] of SIDES) {
      const diag = sx !== 0 && sy !== 0;
      const dx = diag ? d * DIAG : d;
      const dy = diag ? d * DIAG : d;
      const x0 = sx > 0 ? px + dx : sx < 0 ? px - dx - w : px - w / 2;
      const y0 = sy > 0 ? py + dy : sy < 0 ? py - dy - h : py - h / 2;
      out.push({ box: { x0, y0, x1: x0 + w, y1: y0 + h }, ring, side: `${ring}:${sx},${sy}` });
    }
  }
  return out;
}

/**
 * Place labels greedily, in the order given: items [{px, py, r, w, h, prefer}] (prefer:
 * a side key to try first, for labels that should not jump about). `labels` holds the
 * boxes placed so far (a BoxIndex, added to), `markers` the boxes to avoid if possible.
 * Returns per item {box, ring, side} or null (nowhere to go).
 */
export function place(items, labels, markers, gap) {
  const out = [];
  for (const it of items) {
    let cands = candidates(it.px, it.py, it.r, it.w, it.h);
    if (it.prefer) {
      const i = cands.findIndex((c) => c.side === it.prefer);
      if (i > 0) cands = [cands[i], ...cands.slice(0, i), ...cands.slice(i + 1)];
    }
    let chosen = null;
    let fallback = null;
    for (const c of cands) {
      if (labels.hits(c.box, gap)) continue;
      if (!markers || !markers.hits(c.box, 0)) {
        chosen = c;
        break;
      }
      if (!fallback) fallback = c;
    }
    chosen = chosen || fallback;
    if (chosen) labels.add(chosen.box);
    out.push(chosen);
  }
  return out;
}
