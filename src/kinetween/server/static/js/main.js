// The editor: pick or open a clip, mark key poses on the timeline, generate in-betweens (several variants, the
// interpolation for comparison), stitch two clips, download BVH or glTF. Constraints: a key may key only some
// joint groups, the root may follow another clip's path, planted feet may be fixed. All the work is the server's
// (/docs).

import { api, download } from "./api.js";
import { Timeline } from "./timeline.js";
import { Viewer } from "./viewer.js";

const COLORS = [0x2a6df4, 0x16a34a, 0x9333ea, 0xdc2626, 0x0891b2, 0xca8a04, 0xdb2777, 0x4b5563];
const KEY = 0xff7a00, SOURCE = 0x777777, INTERP = 0x999999, PATH = 0x059669;
const $ = (id) => document.getElementById(id);

const state = {
  info: null,      // GET /api/version
  clips: [],
  clip: null,      // {id, name, fps, frames, positions, skeleton}: the clip at the model's frame rate
  keys: [],        // [{src, at, groups}]: the pose of clip frame src is a key pose at output frame at, keying the
                   // joint groups in groups (null: a whole pose)
  groups: [],      // GET /api/joint-groups: [{name, joints}]
  path: null,      // {id, name, xz: [[x, z], ...] per frame at the model's fps}: the clip whose root path is followed
  mode: "clip",    // "clip" | "inbetween" | "stitch": what the view shows
  result: null,    // the last generated motion(s): {kind, fps, frames, keyframes, motions, interpolation, ...}
  selected: 0,     // the variant downloaded and drawn solid
  frame: 0,
  playing: false,
};

const viewer = new Viewer($("view"));
const timeline = new Timeline($("timeline"), {
  onScrub: (f) => setFrame(f),
  onToggle: (f) => toggleKey(f),
  onMove: (key, f) => { key.at = f; state.frame = f; keysChanged(); },
});

function status(message, isError = false) {
  $("status").textContent = message;
  $("status").className = isError ? "error" : "";
}

async function guarded(label, fn) {
  try {
    status(`${label}…`);
    await fn();
  } catch (err) {
    status(err.message, true);
  }
}

// --- what is shown ---------------------------------------------------------------------------------------

function shownFrames() {
  if (state.mode === "clip") return Math.max(state.clip ? state.clip.frames : 1, Number($("length").value) || 1);
  return state.result.frames;
}

function rebuildScene() {
  viewer.clear();
  const clip = state.clip;
  if (state.mode === "clip" && clip) {
    viewer.addFigure(clip.skeleton, clip.positions, COLORS[0]);
    if ($("show-keys").checked) state.keys.forEach((k) => viewer.addGhost(clip.skeleton, clip.positions[k.src], KEY));
  } else if (state.result) {
    const r = state.result, skeleton = r.skeleton;
    const order = r.motions.map((_, i) => i).sort((a, b) => (a === state.selected ? -1 : b === state.selected ? 1 : 0));
    order.forEach((i) => viewer.addFigure(skeleton, r.motions[i].positions, COLORS[i % COLORS.length],
                                           i === state.selected ? 1 : 0.45));
    if (r.interpolation) viewer.addFigure(skeleton, r.interpolation, INTERP, 0.7);
    if ($("show-source").checked && clip && r.kind === "inbetween") {
      viewer.addFigure(skeleton, clip.positions, SOURCE, 0.3);
    }
    if ($("show-keys").checked) {
      const lead = r.motions[state.selected].positions;
      r.keyframes.forEach((f) => viewer.addGhost(skeleton, lead[f], KEY));
    }
  }
  const frames = shownFrames(), path = shownPath();
  viewer.setPath(path, PATH);
  timeline.set({ frames, keys: state.mode === "stitch" ? [] : state.keys, editable: state.mode !== "stitch",
                 spans: state.mode === "stitch" ? state.result.transitions : [],
                 path: path ? [0, path.length - 1] : null });
  setFrame(Math.min(state.frame, frames - 1));
}

function shownPath() {
  // The root path drawn on the ground: the one the shown result followed, or the one chosen for the next result.
  if (state.mode === "stitch") return null;
  const path = state.mode === "inbetween" ? state.result.path : state.path;
  const frames = state.mode === "inbetween" ? state.result.frames : Number($("length").value) || 1;
  return path ? path.xz.slice(0, frames) : null;
}

function setFrame(f) {
  state.frame = f;
  const isKey = state.mode === "inbetween" && state.result.keyframes.includes(f);
  const groups = isKey && state.result.joints[f];
  viewer.show(f, isKey);
  timeline.set({ current: f });
  $("frame-label").textContent = `frame ${f} / ${shownFrames() - 1}`
    + (isKey ? ` (key pose${groups ? `: ${groups.join("+")}` : ""})` : "");
  showKeyJoints();
}

const keyLabel = (k) => (k.src === k.at ? `${k.at}` : `${k.at}←${k.src}`)
  + (k.groups ? ` (${k.groups.join("+")})` : "");

function keysChanged() {
  state.keys.sort((a, b) => a.at - b.at);
  $("key-list").textContent = state.keys.length ? "keys at " + state.keys.map(keyLabel).join(", ") : "no key poses";
  rebuildScene();
}

function toggleKey(frame) {
  const i = state.keys.findIndex((k) => k.at === frame);
  if (i >= 0) state.keys.splice(i, 1);
  else if (state.clip && frame < state.clip.frames) {
    state.keys.push({ src: frame, at: frame, groups: null });
    state.frame = frame;  // the playhead goes to a new key, so that its joint groups can be chosen
  } else {
    return status(`frame ${frame} is past the end of the clip (${state.clip ? state.clip.frames : 0} frames)`, true);
  }
  keysChanged();
}

// --- joint groups of a key -------------------------------------------------------------------------------

function buildGroupBoxes() {
  // One checkbox per joint group of the model's skeleton; hovering shows its joints.
  for (const g of state.groups) {
    const label = document.createElement("label");
    label.title = g.joints.join(", ");
    const box = Object.assign(document.createElement("input"), { type: "checkbox", value: g.name });
    box.addEventListener("change", () => setGroups(g.name, box.checked));
    label.append(box, ` ${g.name}`);
    $("group-boxes").appendChild(label);
  }
}

function showKeyJoints() {
  // The joint groups of the key at the playhead ("all": a whole pose); hidden when the playhead is on no key.
  const key = state.mode === "stitch" ? null : state.keys.find((k) => k.at === state.frame);
  $("key-joints").hidden = !key;
  if (!key) return;
  $("key-joints-title").textContent = `the key at ${key.at} keys`;
  for (const box of $("group-boxes").querySelectorAll("input")) {
    box.checked = key.groups ? key.groups.includes(box.value) : box.value === "all";
  }
}

function setGroups(name, on) {
  // Checking "all" (or unchecking the last group) makes the key a whole pose again; any other group, a partial key.
  const key = state.keys.find((k) => k.at === state.frame);
  if (!key) return;
  const chosen = (key.groups || []).filter((g) => g !== name).concat(on && name !== "all" ? [name] : []);
  key.groups = (name === "all" && on) || !chosen.length ? null
    : state.groups.map((g) => g.name).filter((g) => chosen.includes(g));
  keysChanged();
}

// --- clips -----------------------------------------------------------------------------------------------

async function refreshClips(selectId) {
  state.clips = (await api.clips()).clips;
  for (const sel of [$("clip-select"), $("stitch-select"), $("path-select")]) {
    const keep = sel === $("clip-select") ? selectId || sel.value : sel.value;
    sel.innerHTML = "";
    if (sel === $("path-select")) sel.add(new Option("no clip (the root is generated)", ""));
    for (const c of state.clips) {
      const o = new Option(`${c.name} (${c.frames} f, ${c.fps} fps)`, c.id);
      o.disabled = !c.maps_onto_model;
      sel.add(o);
    }
    if (keep && state.clips.some((c) => c.id === keep)) sel.value = keep;
  }
}

async function loadClip(id) {
  const fps = state.info.model.fps;
  const data = await api.clip(id, fps);
  state.clip = { id, name: data.name, fps, frames: data.motion.frames, positions: data.motion.positions,
                 skeleton: data.skeleton, sourceFrames: data.frames, sourceFps: data.fps };
  const n = state.clip.frames;
  state.keys = [];
  state.mode = "clip";
  state.frame = 0;
  $("length").value = Math.min(n, state.info.model.window);
  $("clip-info").textContent = `${data.frames} frames at ${data.fps} fps = ${n} frames at the model's ${fps} fps`;
  viewer.frameScene(state.clip.positions, state.clip.skeleton);
  $("back").disabled = true;
  const other = state.clips.find((c) => c.maps_onto_model && c.id !== id);
  if ($("stitch-select").value === id && other) $("stitch-select").value = other.id;
  keysChanged();
  status(`loaded ${data.name}`);
}

async function loadPath(id) {
  // The clip whose root path the next in-between follows: its trajectory joint on the ground, at the model's fps.
  state.path = null;
  if (id) {
    const data = await api.clip(id, state.info.model.fps);
    const j = data.skeleton.trajectory_joint;
    state.path = { id, name: data.name, xz: data.motion.positions.map((pose) => [pose[j][0], pose[j][2]]) };
  }
  rebuildScene();
  status(state.path ? `the root will follow the path of ${state.path.name} (${state.path.xz.length} frames)`
                    : "no root path");
}

// --- generating ------------------------------------------------------------------------------------------

function samplingRequest() {
  return { seed: Number($("seed").value) || 0, sampler: $("sampler").value,
           num_inference_steps: Number($("steps").value), noise_scale: Number($("noise-scale").value) };
}

function constraintsRequest() {
  // joints: {"40": ["legs"]} for the partial keys (the others are whole poses); path_clip; fix_feet.
  const out = {};
  const partial = state.keys.filter((k) => k.groups);
  if (partial.length) out.joints = Object.fromEntries(partial.map((k) => [String(k.at), k.groups]));
  if (state.path) Object.assign(out, { path_clip: state.path.id, path_facing: $("path-facing").checked });
  if ($("fix-feet").checked) out.fix_feet = true;
  return out;
}

function constraintsText(r) {
  const parts = Object.entries(r.joints).map(([f, groups]) => `${groups.join("+")} at ${f}`);
  if (r.path) parts.push(`root path of ${r.path.name}${r.pathFacing ? " with its facing" : ""}`);
  if (r.fixFeet) parts.push("feet fixed");
  return parts.length ? `; ${parts.join(", ")}` : "";
}

async function generate() {
  if (!state.clip) throw new Error("open a clip first");
  if (!state.keys.length) throw new Error("mark at least one key pose on the timeline first");
  const request = { clip: state.clip.id, pose_frames: state.keys.map((k) => k.src), at: state.keys.map((k) => k.at),
                    length: Number($("length").value), num_samples: Number($("samples").value),
                    ...samplingRequest(), ...constraintsRequest() };
  const t0 = performance.now();
  const [out, interp] = await Promise.all([
    api.inbetween(request),
    $("interp").checked ? api.inbetween({ ...request, num_samples: 1, method: "interpolation", include_bvh: false })
                        : null,
  ]);
  const roundTrip = (performance.now() - t0) / 1000;
  showResult({ kind: "inbetween", fps: out.fps, frames: out.frames, keyframes: out.keyframes, seed: out.seed,
               noiseScale: out.noise_scale, skeleton: out.skeleton, motions: out.motions, seconds: out.seconds,
               roundTrip,
               interpolation: interp ? interp.motions[0].positions : null, warnings: out.warnings || [],
               joints: request.joints || {}, path: state.path, pathFacing: request.path_facing,
               fixFeet: !!request.fix_feet,
               name: `${state.clip.name.replace(/\.bvh$/i, "")}_inbetween_seed${out.seed}` });
}

async function stitch() {
  const a = state.clip, b = $("stitch-select").value;
  if (!a || !b) throw new Error("open a clip and choose the clip to stitch after it");
  const request = { clips: [{ clip: a.id }, { clip: b }], transition: Number($("transition").value),
                    ...samplingRequest() };
  const t0 = performance.now();
  const out = await api.stitch(request);
  showResult({ kind: "stitch", fps: out.fps, frames: out.frames, keyframes: [], seed: out.seed,
               skeleton: out.skeleton, motions: [out.motion], seconds: out.seconds, transitions: out.transitions,
               roundTrip: (performance.now() - t0) / 1000, interpolation: null, warnings: [], joints: {}, path: null,
               name: `${a.name.replace(/\.bvh$/i, "")}_stitched` });
}

function showResult(result) {
  state.result = result;
  state.mode = result.kind;
  state.selected = 0;
  const info = $("result-info");
  const what = result.kind === "stitch"
    ? `stitched: ${result.frames} frames at ${result.fps} fps, transition${result.transitions.length > 1 ? "s" : ""} `
      + result.transitions.map(([a, b]) => `${a}-${b}`).join(", ")
    : `${result.motions.length} variant${result.motions.length > 1 ? "s" : ""} of ${result.frames} frames at `
      + `${result.fps} fps, key poses at ${result.keyframes.join(", ")}${constraintsText(result)}`;
  info.textContent = `${what}; generated in ${result.seconds.toFixed(3)} s (round trip ${result.roundTrip.toFixed(3)} s)`;
  Object.assign(info.dataset, { kind: result.kind, frames: result.frames, variants: result.motions.length,
                                keyframes: result.keyframes.join(","),
                                joints: Object.entries(result.joints).map(([f, g]) => `${f}:${g.join(",")}`).join(";"),
                                path: result.path ? result.path.id : "", fixFeet: result.fixFeet ? "true" : "" });
  const box = $("variants");
  box.innerHTML = "";
  result.motions.forEach((_, i) => {
    const label = document.createElement("label");
    const color = `#${COLORS[i % COLORS.length].toString(16).padStart(6, "0")}`;
    label.innerHTML = `<input type="radio" name="variant" value="${i}" ${i ? "" : "checked"}>`
      + `<span class="swatch" style="background:${color}"></span>${i + 1}`;
    label.querySelector("input").addEventListener("change", () => { state.selected = i; rebuildScene(); });
    box.appendChild(label);
  });
  for (const id of ["download-bvh", "download-glb", "back"]) $(id).disabled = false;
  state.frame = 0;
  rebuildScene();
  status(`done: ${what}` + (result.warnings.length ? ` (warning: ${result.warnings.join("; ")})` : ""));
}

// --- playback and wiring ---------------------------------------------------------------------------------

let last = 0;
function tick(now) {
  if (state.playing) {
    const fps = state.mode === "stitch" ? state.result.fps : state.info.model.fps;
    if (now - last >= 1000 / fps) {
      last = now;
      setFrame((state.frame + 1) % shownFrames());
    }
    requestAnimationFrame(tick);
  }
}

function play(on = !state.playing) {
  state.playing = on;
  $("play").textContent = on ? "❚❚" : "▶";
  if (on) requestAnimationFrame(tick);
}

function wire() {
  $("clip-select").addEventListener("change", (e) => guarded("loading", () => loadClip(e.target.value)));
  $("file-input").addEventListener("change", (e) => guarded("uploading", async () => {
    const file = e.target.files[0];
    if (!file) return;
    const clip = await api.upload(file.name, await file.text());
    await refreshClips(clip.id);
    await loadClip(clip.id);
    e.target.value = "";
  }));
  $("toggle-key").addEventListener("click", () => toggleKey(state.frame));
  $("clear-keys").addEventListener("click", () => { state.keys = []; keysChanged(); });
  $("generate").addEventListener("click", () => guarded("generating", generate));
  $("variant").addEventListener("click", () => {
    $("seed").value = (Number($("seed").value) || 0) + 1;
    guarded("generating", generate);
  });
  $("stitch").addEventListener("click", () => guarded("stitching", stitch));
  $("play").addEventListener("click", () => play());
  $("follow").addEventListener("change", (e) => { viewer.follow = e.target.checked; viewer.lastRoot = null; });
  for (const id of ["show-keys", "show-source"]) $(id).addEventListener("change", () => rebuildScene());
  $("path-select").addEventListener("change", (e) => guarded("loading the path", () => loadPath(e.target.value)));
  $("length").addEventListener("change", () => rebuildScene());
  $("back").addEventListener("click", () => { state.mode = "clip"; $("back").disabled = true; rebuildScene(); });
  $("download-bvh").addEventListener("click", () => {
    const m = state.result.motions[state.selected];
    download(new Blob([m.bvh], { type: "text/plain" }), `${state.result.name}_${state.selected}.bvh`);
  });
  $("download-glb").addEventListener("click", () => guarded("converting", async () => {
    const name = `${state.result.name}_${state.selected}`;
    download(await api.convert({ motion: state.result.motions[state.selected].bvh, format: "glb", name }),
             `${name}.glb`);
    status(`downloaded ${name}.glb`);
  }));
  document.addEventListener("keydown", (e) => {
    if (e.target.tagName === "INPUT" || e.target.tagName === "SELECT") return;
    if (e.key === " ") { e.preventDefault(); play(); }
    else if (e.key === "k") toggleKey(state.frame);
    else if (e.key === "ArrowRight") setFrame(Math.min(state.frame + 1, shownFrames() - 1));
    else if (e.key === "ArrowLeft") setFrame(Math.max(state.frame - 1, 0));
  });
}

async function start() {
  state.info = await api.version();
  const m = state.info.model;
  $("model-info").textContent = `model ${m.checkpoint}, ${(m.parameters / 1e6).toFixed(2)} M parameters, `
    + `${m.skeleton.names.length} joints, ${m.fps} fps, window ${m.window}`;
  for (const s of state.info.samplers) $("sampler").add(new Option(s, s));
  $("sampler").value = state.info.defaults.sampler;
  $("steps").value = state.info.defaults.num_inference_steps;
  $("noise-scale").value = state.info.defaults.noise_scale;
  state.groups = (await api.jointGroups()).groups;
  buildGroupBoxes();
  wire();
  await refreshClips();
  const first = state.clips.find((c) => c.maps_onto_model);
  if (first) await loadClip(first.id);
  window.kinetweenEditor.ready = true;
}

window.kinetweenEditor = { state, ready: false, setFrame, toggleKey, timeline, viewer };
guarded("starting", start);
