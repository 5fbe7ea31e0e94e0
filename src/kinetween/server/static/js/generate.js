// Generating: the in-between request built from the shot (key poses from the clip while none is posed, else a
// BVH of the key poses), run as a job with a progress bar, a queue position and a cancel button (the
// synchronous endpoint where the server has no job API), stitching, the download at the chosen frame rate, and
// the export of a job list for `kinetween inbetween --jobs`.

import { api, download } from "./api.js";
import { writeBVH } from "./bvh.js";
import { drawnSkeleton, persist, rebuildScene, state, status } from "./main.js";
import * as R from "./result.js";
import { jobsExport } from "./work.js";

const $ = (id) => document.getElementById(id);

function samplingRequest() {
  return { seed: Number($("seed").value) || 0, sampler: $("sampler").value,
           num_inference_steps: Number($("steps").value), noise_scale: Number($("noise-scale").value),
           plant_feet: $("plant-feet").checked, smooth_keys: $("smooth-keys").checked };
}

function constraintsRequest() {
  const out = {};
  const partial = state.keys.filter((k) => k.groups);
  if (partial.length) out.joints = Object.fromEntries(partial.map((k) => [String(k.at), k.groups]));
  if (state.path) Object.assign(out, { path_clip: state.path.id, path_facing: $("path-facing").checked });
  if ($("fix-feet").checked) out.fix_feet = true;
  return out;
}

function inbetweenRequest() {
  // The key poses: taken from the clip (pose_frames) while none is posed, else as a BVH of the key poses.
  if (!state.clip) throw new Error("open a clip first");
  if (!state.keys.length) throw new Error("mark at least one key pose on the timeline first");
  const fromClip = state.keys.every((k) => !k.posed && k.src !== null) && state.useClip;
  const keys = fromClip ? { clip: state.clip.id, pose_frames: state.keys.map((k) => k.src) }
    : { motion: writeBVH(state.clip.bvh, state.keys.map((k) => k.values)) };
  return { ...keys, at: state.keys.map((k) => k.at), length: Number($("length").value),
           num_samples: Number($("samples").value), ...samplingRequest(), ...constraintsRequest() };
}

export const task = {};
async function running(kind, request) {
  // The request as a job: progress bar, queue position, a cancel button.
  $("progress").hidden = false;
  $("cancel").hidden = false;
  $("cancel").disabled = false;
  const bar = $("progress-bar");
  try {
    return await api.run(kind, request, { task, onProgress: (j) => {
      bar.max = j.total || 1;
      if (j.total) bar.value = j.done; else bar.removeAttribute("value");
      $("status-text").textContent = j.status === "queued" ? `${kind}: queued, ${j.position} ahead`
        : `${kind}: ${j.total ? `${j.done} of ${j.total} steps (${Math.round(100 * j.done / j.total)} %)`
          : "generating"}…`;
    } });
  } finally {
    $("progress").hidden = true;
    $("cancel").hidden = true;
  }
}

export async function generate() {
  const request = inbetweenRequest();
  const t0 = performance.now();
  const [out, interp] = await Promise.all([
    running("inbetween", request),
    $("interp").checked ? api.run("inbetween", { ...request, num_samples: 1, method: "interpolation",
                                                 include_bvh: false }) : null,
  ]);
  R.show(state, {
    kind: "inbetween", fps: out.fps, frames: out.frames, keyframes: out.keyframes, seed: out.seed,
    noiseScale: out.noise_scale, skeleton: drawnSkeleton(out.skeleton), motions: out.motions, seconds: out.seconds,
    roundTrip: (performance.now() - t0) / 1000, request,
    interpolation: interp ? interp.motions[0].positions : null, warnings: out.warnings || [],
    joints: request.joints || {}, path: state.path, pathFacing: request.path_facing, fixFeet: !!request.fix_feet,
    name: `${state.clip.name.replace(/\.bvh$/i, "")}_inbetween_seed${out.seed}` });
  afterResult();
}

export async function stitch() {
  const a = state.clip, b = $("stitch-select").value;
  if (!a || !b) throw new Error("open a clip and choose the clip to stitch after it");
  const request = { clips: [{ clip: a.id }, { clip: b }], transition: Number($("transition").value),
                    ...samplingRequest() };
  const t0 = performance.now();
  const out = await running("stitch", request);
  R.show(state, { kind: "stitch", fps: out.fps, frames: out.frames, keyframes: [], seed: out.seed,
                  skeleton: drawnSkeleton(out.skeleton), motions: [out.motion], seconds: out.seconds, transitions: out.transitions,
                  roundTrip: (performance.now() - t0) / 1000, interpolation: null, warnings: [], joints: {},
                  path: null, name: `${a.name.replace(/\.bvh$/i, "")}_stitched` });
  afterResult();
}

function afterResult() {
  R.variantButtons(state, rebuildScene);
  for (const id of ["download-bvh", "download-glb", "back"]) $(id).disabled = false;
  state.frame = 0;
  rebuildScene();
  persist();
}

export async function resultBVH() {
  // The selected variant's BVH at the chosen rate: the clip's own, or 15 fps (the same request, resampled).
  const r = state.result, want = Number($("download-fps").value) || r.fps;
  const name = `${r.name}_${state.selected}`;
  if (r.kind !== "inbetween" || Math.abs(want - r.fps) < 1e-6) return { bvh: r.motions[state.selected].bvh, name };
  const out = await running("inbetween", { ...r.request, fps: want, include_positions: false });
  return { bvh: out.motions[state.selected].bvh, name };
}

export function exportJobs() {
  if (!state.clip || !state.keys.length) throw new Error("mark at least one key pose first");
  const name = `${state.clip.name.replace(/\.bvh$/i, "")}_shot`;
  const s = samplingRequest(), c = constraintsRequest();
  const want = Number($("download-fps").value);
  const out = jobsExport({ bvh: state.clip.bvh, keys: state.keys, name, length: Number($("length").value),
                           seed: s.seed, numSamples: Number($("samples").value), joints: c.joints,
                           fixFeet: c.fix_feet, settings: s, fps: want !== state.info.model.fps ? want : null });
  download(new Blob([out.poses], { type: "text/plain" }), `${name}_keys.bvh`);
  download(new Blob([out.jobs], { type: "application/json" }), `${name}_jobs.json`);
  status(`exported ${name}_jobs.json and ${name}_keys.bvh; in their folder run: ${out.command}`
         + (state.path ? " (the root path is not exported: add path_from to the job)" : ""));
}
