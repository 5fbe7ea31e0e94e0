// Work that is never lost: undo/redo over snapshots of the shot (clip, keys with their poses, settings), the
// work saved in the browser's localStorage after every change and restored on reload, and the export of a job
// list that `kinetween inbetween --jobs` runs.

import { writeBVH } from "./bvh.js";

const STORE = "kinetween.editor.work";
const LIMIT = 200;  // undo steps kept

export class History {
  // capture(): the document (JSON-able); restore(doc): make it current (may be async). commit() after each edit.
  constructor(capture, restore, onChange = () => {}) {
    Object.assign(this, { capture, restore, onChange });
    this.undos = [];
    this.redos = [];
    this.last = null;
    this.busy = false;
  }

  reset() {
    this.undos = [];
    this.redos = [];
    this.last = JSON.stringify(this.capture());
    this.onChange();
  }

  commit(label) {
    if (this.busy) return false;
    const now = JSON.stringify(this.capture());
    if (now === this.last) return false;
    if (this.last !== null) this.undos.push({ doc: this.last, label });
    if (this.undos.length > LIMIT) this.undos.shift();
    this.redos = [];
    this.last = now;
    this.onChange(label);
    return true;
  }

  async step(from, to) {
    if (!from.length || this.busy) return null;
    const { doc, label } = from.pop();
    to.push({ doc: this.last, label });
    this.busy = true;
    try {
      await this.restore(JSON.parse(doc));
    } finally {
      this.busy = false;
    }
    this.last = doc;
    this.onChange(label);
    return label;
  }

  undo() { return this.step(this.undos, this.redos); }
  redo() { return this.step(this.redos, this.undos); }
}

export function save(work) {
  // The work in localStorage; a result too large for the browser's quota is left out (the keys never are).
  const write = (w) => localStorage.setItem(STORE, JSON.stringify(w));
  try {
    write(work);
    return true;
  } catch {
    try {
      write({ ...work, result: null, upload: work.upload && work.upload.length < 2e6 ? work.upload : null });
    } catch { /* nothing fits: the work stays in this page only */ }
    return false;
  }
}

export function load() {
  try {
    const text = localStorage.getItem(STORE);
    return text ? JSON.parse(text) : null;
  } catch {
    return null;
  }
}

export function forget() {
  localStorage.removeItem(STORE);
}

export function jobsExport({ bvh, keys, name, length, seed, numSamples, joints, fixFeet, settings, fps }) {
  // -> {jobs: the JSON text, poses: the key poses' BVH text, command}: the key poses (as posed, whatever their
  // source) in `${name}_keys.bvh`, placed at their frames; `kinetween inbetween --jobs` run in the folder of the
  // two files writes `${name}.bvh` (one file per variant with --samples).
  const poses = `${name}_keys.bvh`;
  const job = { poses, at: keys.map((k) => k.at), out: `${name}.bvh`, length, seed };
  if (joints && Object.keys(joints).length) job.joints = joints;
  if (fixFeet) job.fix_feet = true;
  const flags = [`--sampler ${settings.sampler}`, `--num-inference-steps ${settings.num_inference_steps}`,
                 `--noise-scale ${settings.noise_scale}`];
  if (numSamples > 1) flags.push(`--samples ${numSamples}`);
  if (fps) flags.push(`--fps ${fps}`);
  return { jobs: JSON.stringify([job], null, 2) + "\n",
           poses: writeBVH(bvh, keys.map((k) => k.values)),
           command: `kinetween inbetween --jobs ${name}_jobs.json ${flags.join(" ")}` };
}
