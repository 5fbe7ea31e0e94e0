// A generated result on the page: its summary, the variant switcher, its figures (variants overlaid, side by
// side, or one at a time), and the channel values of a generated frame (to key the pose on screen).

import * as THREE from "three";
import { parseBVH } from "./bvh.js";

export const COLORS = [0x374151, 0x16a34a, 0x9333ea, 0xdc2626, 0x0891b2, 0xca8a04, 0xdb2777, 0x78350f];  // not the
// left/right blue and orange
const INTERP = 0x999999, SOURCE = 0x777777;
const $ = (id) => document.getElementById(id);
const hex = (c) => `#${c.toString(16).padStart(6, "0")}`;

function constraintsText(r) {
  const parts = Object.entries(r.joints).map(([f, groups]) => `${groups.join("+")} at ${f}`);
  if (r.path) parts.push(`root path of ${r.path.name}${r.pathFacing ? " with its facing" : ""}`);
  if (r.fixFeet) parts.push("feet fixed");
  return parts.length ? `; ${parts.join(", ")}` : "";
}

export function show(state, result, { silent = false } = {}) {
  state.result = result;
  state.mode = result.kind;
  state.selected = 0;
  const secs = (n) => `${(n / result.fps).toFixed(2)} s`;
  const what = result.kind === "stitch"
    ? `stitched: ${result.frames} frames at ${result.fps} fps (${secs(result.frames)}), transition`
      + `${result.transitions.length > 1 ? "s" : ""} ` + result.transitions.map(([a, b]) => `${a}-${b}`).join(", ")
    : `${result.motions.length} variant${result.motions.length > 1 ? "s" : ""} of ${result.frames} frames at `
      + `${result.fps} fps (${secs(result.frames)}), key poses at ${result.keyframes.join(", ")}`
      + constraintsText(result);
  const info = $("result-info");
  info.textContent = `${what}; generated in ${result.seconds.toFixed(3)} s `
    + `(round trip ${result.roundTrip.toFixed(3)} s)`;
  Object.assign(info.dataset, { kind: result.kind, frames: result.frames, variants: result.motions.length,
                                keyframes: result.keyframes.join(","),
                                joints: Object.entries(result.joints).map(([f, g]) => `${f}:${g.join(",")}`).join(";"),
                                path: result.path ? result.path.id : "", fixFeet: result.fixFeet ? "true" : "" });
  if (!silent) {
    $("status-text").textContent = `done: ${what}`
      + (result.warnings.length ? ` (warning: ${result.warnings.join("; ")})` : "");
    $("status").className = "";
  }
}

export function variantButtons(state, rebuild) {
  const box = $("variants");
  box.innerHTML = "";
  state.result.motions.forEach((_, i) => {
    const label = document.createElement("label");
    label.innerHTML = `<input type="radio" name="variant" value="${i}" ${i === state.selected ? "checked" : ""}>`
      + `<span class="swatch" style="background:${hex(COLORS[i % COLORS.length])}"></span>${i + 1}`;
    label.querySelector("input").addEventListener("change", () => { state.selected = i; rebuild(); });
    box.appendChild(label);
  });
}

export function selectVariant(state, i, rebuild) {
  if (!state.result) return;
  const n = state.result.motions.length;
  state.selected = ((i % n) + n) % n;
  const box = document.querySelector(`#variants input[value="${state.selected}"]`);
  if (box) box.checked = true;
  rebuild();
}

export function values(result, i, f) {
  // The channel values of frame f of variant i (its BVH, parsed once).
  const m = result.motions[i];
  if (!m._bvh) Object.defineProperty(m, "_bvh", { value: parseBVH(m.bvh, "the result"), writable: true });
  const frames = m._bvh.frames;
  return frames[Math.min(f, frames.length - 1)].slice();
}

export function addFigures(viewer, state, layout, showSource) {
  // overlay: the selected variant solid, the others see-through; side: every variant solid, side by side (the
  // selected one leads, the others a figure's height apart along X); one: the selected variant only.
  const r = state.result, skeleton = r.skeleton;
  const order = r.motions.map((_, i) => i).filter((i) => layout !== "one" || i === state.selected)
    .sort((a, b) => (a === state.selected ? -1 : b === state.selected ? 1 : a - b));
  const frames = r.frames;
  order.forEach((i, k) => {
    // side by side: the selected one in the middle, the others to its right and left in turn
    const positions = r.motions[i].positions, lead = i === state.selected;
    const place = k === 0 ? 0 : (k % 2 ? 1 : -1) * Math.ceil(k / 2);
    const offset = layout === "side" ? viewer.fromUpright([place * viewer.height * 0.75, 0, 0]) : null;
    viewer.addFigure(skeleton, (f) => positions[f], { color: COLORS[i % COLORS.length], frames, offset,
                                                     opacity: lead || layout === "side" ? 1 : 0.35,
                                                     sided: lead || layout === "side" });
  });
  if (r.interpolation) {
    const p = r.interpolation;
    viewer.addFigure(skeleton, (f) => p[f], { color: INTERP, opacity: 0.5, sided: false, frames });
  }
  if (showSource && state.clip && r.kind === "inbetween") {
    const p = state.clip.positions;
    viewer.addFigure(skeleton, (f) => p[Math.min(f, p.length - 1)], { color: SOURCE, opacity: 0.25, sided: false,
                                                                      frames });
  }
}
