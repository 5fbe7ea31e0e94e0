// The editor: a shot is key poses on a timeline, each a pose of the loaded clip, a generated frame or a pose made
// by hand (posing.js), at the model's frame rate; generate in-betweens (variants, the interpolation for
// comparison), stitch two clips, download BVH or glTF at the clip's own rate. Every edit is an undo step and the
// work is kept in the browser (work.js); requests are built and run in generate.js (the work is the server's:
// /static/help.html).

import { api } from "./api.js";
import { mirrorPose, parseBVH, positionsOf, standingPose } from "./bvh.js";
import { Posing } from "./posing.js";
import { moveNote as rigMoveNote, rigNote, rigOf, upOf } from "./rig.js";
import { Timeline } from "./timeline.js";
import { Viewer } from "./viewer.js";
import { History, load, save } from "./work.js";
import * as R from "./result.js";

const $ = (id) => document.getElementById(id);
const SETTINGS = ["length", "samples", "seed", "sampler", "steps", "noise-scale", "fix-feet", "interp", "path-facing",
                  "transition", "stitch-select", "download-fps", "layout", "onion"];

const state = {
  info: null,      // GET /api/version
  clips: [],
  clip: null,      // {id, name, fps, frames, positions, skeleton (with sides, head), bvh (parsed, at the model's
                   // fps; bvh.rig: rig.js's view of the clip's rig), rig (the server's mapping), sourceFps, ...}
  useClip: true,   // false: a shot from posed keys only (the clip gives the skeleton; between keys a key is held)
  upload: null,    // {id, name, text}: the BVH text of an uploaded clip (restored to a server that lost it)
  keys: [],        // [{at, src, values, posed, groups}]: the pose `values` (a BVH frame) is a key at output frame
                   // `at`; src: the clip frame it came from (null: generated or posed by hand); posed: edited
  groups: [],      // GET /api/joint-groups: [{name, joints}]
  path: null,      // {id, name, xz}: the clip whose root path is followed
  mode: "edit",    // "edit" | "inbetween" | "stitch": what the view shows
  result: null,
  selected: 0,     // the variant downloaded and drawn solid
  frame: 0,
  playing: false,
  clipboard: null, // a copied pose (values)
};

const viewer = new Viewer($("view"));
const timeline = new Timeline($("timeline"), {
  onScrub: (f) => setFrame(f),
  onAdd: (f) => { setFrame(f); keyOnScreen(); },
  onSelect: (key) => { timeline.range = null; setFrame(key.at); },
  onMoveKeys: (frames, delta) => edit("move keys", () => {
    for (const k of state.keys) if (frames.includes(k.at)) k.at += delta;
    state.frame = Math.min(Math.max(state.frame + delta, 0), shownFrames() - 1);
  }),
  onRange: (r) => status(`frames ${r[0]}-${r[1]} selected (${seconds(r[0])}-${seconds(r[1])}): K keys them, Delete `
                         + "removes their keys, L loops them"),
});
const history = new History(capture, restore, () => {
  $("undo").disabled = !history.undos.length;
  $("redo").disabled = !history.redos.length;
  persist();
});

function status(message, isError = false) {
  $("status-text").textContent = message;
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

const fps = () => (state.mode === "stitch" ? state.result.fps : state.info.model.fps);
const seconds = (f) => `${(f / fps()).toFixed(2)} s`;

// --- the shot's poses ------------------------------------------------------------------------------------

function keyPositions(k) {
  if (!k._pos) Object.defineProperty(k, "_pos", { value: positionsOf(state.clip.bvh, k.values), writable: true });
  return k._pos;
}

function editPose(f) {
  // The shot at frame f: a key's pose, else the clip's frame, else the key before it held (the one after at first).
  const key = state.keys.find((k) => k.at === f);
  if (key) return keyPositions(key);
  if (state.useClip && f < state.clip.frames) return state.clip.positions[f];
  const before = state.keys.filter((k) => k.at < f).pop() || state.keys[0];
  return before ? keyPositions(before) : positionsOf(state.clip.bvh, restAt(0));
}

function restAt(f) {
  // The rest pose (standing, arms down) where the clip's frame f has its root, on its ground.
  const bvh = state.clip.bvh;
  return standingPose(bvh, bvh.frames[Math.min(f, bvh.frames.length - 1)]);
}

function valuesOnScreen(f = state.frame) {
  // The channel values of the pose on screen at f: a key's, a generated frame's, or the clip's.
  const key = state.keys.find((k) => k.at === f);
  if (state.mode === "inbetween") return R.values(state.result, state.selected, f);
  if (key) return key.values.slice();
  if (state.useClip && f < state.clip.frames) return state.clip.bvh.frames[f].slice();
  const before = state.keys.filter((k) => k.at < f).pop() || state.keys[0];
  return before ? before.values.slice() : restAt(0);
}

function edit(label, fn) {
  fn();
  state.keys.sort((a, b) => a.at - b.at);
  keysChanged();
  history.commit(label);
}

function keyOnScreen(frames = null) {
  // Key the pose on screen at the playhead (or at each frame of the selected range); a key there is replaced.
  if (!state.clip) return status("open a clip first", true);
  if (state.mode === "stitch") return status("a stitched result has no key poses: Back to the shot first", true);
  const list = frames || [state.frame];
  const past = list.find((f) => f >= shownFrames());
  if (past !== undefined) return status(`frame ${past} is past the end of the shot (${shownFrames()} frames)`, true);
  edit(list.length > 1 ? `key frames ${list[0]}-${list[list.length - 1]}` : `key frame ${list[0]}`, () => {
    for (const f of list) {
      const fromClip = state.mode === "edit" && state.useClip && f < state.clip.frames
        && !state.keys.some((k) => k.at === f && k.posed);
      const old = state.keys.find((k) => k.at === f);
      const values = valuesOnScreen(f);
      state.keys = state.keys.filter((k) => k.at !== f);
      state.keys.push({ at: f, src: fromClip ? (old && old.src !== null ? old.src : f) : null, values,
                        posed: !fromClip, groups: old ? old.groups : null });
    }
  });
  status(list.length > 1 ? `keyed frames ${list[0]}-${list[list.length - 1]}` : `keyed frame ${list[0]}`);
}

function deleteKeys() {
  const range = timeline.range;
  const gone = state.keys.filter((k) => timeline.selected.has(k.at) || (range && k.at >= range[0] && k.at <= range[1]));
  if (!gone.length) return status("no key selected: click a key (shift adds) or drag over frames first", true);
  edit(`delete ${gone.length} key${gone.length > 1 ? "s" : ""}`, () => {
    state.keys = state.keys.filter((k) => !gone.includes(k));
  });
  timeline.selected = new Set();
  status(`deleted the key${gone.length > 1 ? "s" : ""} at ${gone.map((k) => k.at).join(", ")} (Ctrl+Z restores)`);
}

// --- what is shown ---------------------------------------------------------------------------------------

function shownFrames() {
  if (state.mode !== "edit") return state.result.frames;
  const clipFrames = state.clip && state.useClip ? state.clip.frames : 1;
  const last = state.keys.length ? state.keys[state.keys.length - 1].at + 1 : 1;
  return Math.max(clipFrames, Number($("length").value) || 1, last);
}

function rebuildScene() {
  viewer.clear();
  if (!state.clip) return;
  if (state.mode === "edit") {
    viewer.addFigure(state.clip.skeleton, editPose, { color: 0x6b7280, frames: shownFrames() });
    viewer.setKeyGhost(state.clip.skeleton, () => null);
  } else {
    R.addFigures(viewer, state, $("layout").value, $("show-source").checked);
    viewer.setKeyGhost(state.result.skeleton, (f) => {
      const key = $("show-keys").checked && state.mode === "inbetween" && state.keys.find((k) => k.at === f);
      return key ? keyPositions(key) : null;
    });
  }
  const frames = shownFrames(), path = shownPath();
  viewer.setPath(path, 0x059669);
  timeline.set({ frames, fps: fps(), keys: state.mode === "stitch" ? [] : state.keys, editable: state.mode !== "stitch",
                 spans: state.mode === "stitch" ? state.result.transitions : [],
                 path: path ? [0, path.length - 1] : null });
  if (timeline.loop && timeline.loop[1] >= frames) timeline.loop = null;
  const modelFps = state.info.model.fps, clipFps = state.clip.sourceFps;
  $("length-s").textContent = `(${((Number($("length").value) || 0) / modelFps).toFixed(2)} s at ${modelFps} fps)`;
  const transition = Number($("transition").value) || 0;
  $("transition-s").textContent = `(${(transition / clipFps).toFixed(2)} s at ${clipFps} fps)`;
  $("back").disabled = !state.result;
  $("back").textContent = state.mode === "edit" ? "Show the result" : "Back to the shot";
  setFrame(Math.min(state.frame, frames - 1));
  posing.place();
}

function shownPath() {
  if (state.mode === "stitch") return null;
  const path = state.mode === "inbetween" ? state.result.path : state.path;
  const frames = state.mode === "inbetween" ? state.result.frames : Number($("length").value) || 1;
  return path ? path.xz.slice(0, frames) : null;
}

function setFrame(f) {
  state.frame = f;
  const key = state.mode !== "stitch" && state.keys.find((k) => k.at === f);
  viewer.show(f);
  timeline.set({ current: f });
  $("frame-label").textContent = `frame ${f} / ${shownFrames() - 1} · ${seconds(f)} / ${seconds(shownFrames() - 1)}`
    + (key ? ` (key pose${key.groups ? `: ${key.groups.join("+")}` : ""}${key.posed ? ", posed" : ""})` : "");
  showKeyJoints();
  if (!viewer.gizmo.dragging) posing.place();
}

const keyLabel = (k) => (k.posed ? `${k.at}✎` : k.src === k.at ? `${k.at}` : `${k.at}←${k.src}`)
  + (k.groups ? ` (${k.groups.join("+")})` : "");

function keysChanged() {
  state.keys.sort((a, b) => a.at - b.at);
  $("key-list").textContent = state.keys.length ? "keys at " + state.keys.map(keyLabel).join(", ") : "no key poses";
  rebuildScene();
}

// --- joint groups of a key -------------------------------------------------------------------------------

function buildGroupBoxes() {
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
  const key = state.mode === "stitch" ? null : state.keys.find((k) => k.at === state.frame);
  $("key-joints").hidden = !key;
  if (!key) return;
  $("key-joints-title").textContent = `the key at ${key.at} keys`;
  for (const box of $("group-boxes").querySelectorAll("input")) {
    box.checked = key.groups ? key.groups.includes(box.value) : box.value === "all";
  }
}

function setGroups(name, on) {
  const key = state.keys.find((k) => k.at === state.frame);
  if (!key) return;
  edit(`joint groups of the key at ${key.at}`, () => {
    const chosen = (key.groups || []).filter((g) => g !== name).concat(on && name !== "all" ? [name] : []);
    key.groups = (name === "all" && on) || !chosen.length ? null
      : state.groups.map((g) => g.name).filter((g) => chosen.includes(g));
  });
}

// --- posing ----------------------------------------------------------------------------------------------

const posing = new Posing({
  viewer,
  rootJoint: () => state.clip.skeleton.trajectory_joint || 0,
  context: () => (state.clip && state.mode !== "stitch" ? { bvh: state.clip.bvh, values: valuesOnScreen() } : null),
  begin: () => {
    // A pose is edited on the key at the playhead: the pose on screen is keyed first when there is none, and
    // the view goes back to the shot (a generated frame becomes a posed key).
    if (state.mode !== "edit" || !state.keys.some((k) => k.at === state.frame)) {
      const values = valuesOnScreen();
      state.keys = state.keys.filter((k) => k.at !== state.frame);
      state.keys.push({ at: state.frame, src: null, values, posed: true, groups: null });
      state.mode = "edit";
      keysChanged();
    }
    return state.keys.find((k) => k.at === state.frame).values.slice();
  },
  apply: (values) => {
    const key = state.keys.find((k) => k.at === state.frame);
    key.values = values;
    key.posed = true;
    key.src = null;
    key._pos = null;
    viewer.show(state.frame);
  },
  end: () => { keysChanged(); history.commit("pose"); },
  selected: (j, mode) => {
    $("joint-select").value = String(j);
    $("joint-label").textContent = j < 0 ? "click a joint of the figure"
      : `${state.clip.skeleton.names[j]}: ${mode === "rotate" ? "rotate" : posing.isRoot(state.clip.bvh, j)
        ? "move the root" : "move (IK)"}`;
    $("mode-rotate").classList.toggle("on", mode === "rotate");
    $("mode-move").classList.toggle("on", mode === "move");
  },
});

function moveNote() {
  return rigMoveNote(state.clip.skeleton.names, posing.joint, state.clip.bvh.rig);
}

function drawnSkeleton(skeleton) {
  // A result's skeleton with the clip's sides and head, when it is the clip's rig.
  const clip = state.clip && state.clip.skeleton;
  const same = clip && skeleton.names.length === clip.names.length && skeleton.names.every((n, j) => n === clip.names[j]);
  return same ? { ...skeleton, sides: clip.sides, head: clip.head } : skeleton;
}

function jointChoices() {
  // The joint list beside the figure: every drawn joint by name (a finger is small to click).
  const sel = $("joint-select"), sk = state.clip.skeleton;
  sel.innerHTML = "";
  sel.add(new Option("pick a joint by name…", "-1"));
  sk.names.forEach((n, j) => { if (j >= (sk.trajectory_joint || 0)) sel.add(new Option(n, String(j))); });
  sel.value = String(posing.joint);
}

function poseEdit(label, fn) {
  // An edit of the whole pose at the playhead (mirror, paste, rest pose): one undo step.
  if (!state.clip || state.mode === "stitch") return status("open a clip first", true);
  const values = posing.host.begin();
  posing.host.apply(fn(values));
  posing.host.end();
  status(`${label} at frame ${state.frame}`);
}

// --- clips -----------------------------------------------------------------------------------------------

async function refreshClips(selectId) {
  state.clips = (await api.clips()).clips;
  for (const sel of [$("clip-select"), $("stitch-select"), $("path-select")]) {
    const keep = sel === $("clip-select") ? selectId || sel.value : sel.value;
    sel.innerHTML = "";
    if (sel === $("path-select")) sel.add(new Option("no clip (the root is generated)", ""));
    for (const c of state.clips) {
      const o = new Option(`${c.name} (${c.frames} f, ${c.fps} fps, ${c.duration_s.toFixed(1)} s)`, c.id);
      o.disabled = !c.maps_onto_model;
      sel.add(o);
    }
    if (keep && state.clips.some((c) => c.id === keep)) sel.value = keep;
  }
}

async function loadClip(id, { keep = false } = {}) {
  const modelFps = state.info.model.fps;
  const data = await api.clip(id, modelFps, true);
  const bvh = parseBVH(data.motion.bvh, data.name);
  const sk = data.skeleton;
  const rig = rigOf(sk.names, sk.parents, data.rig || null);
  if (bvh.names.length === sk.names.length && bvh.names.every((n, j) => n === sk.names[j])) bvh.rig = rig;
  bvh.up = upOf(data.motion.positions, rig, sk.trajectory_joint || 0);
  state.clip = { id, name: data.name, fps: modelFps, frames: data.motion.frames, positions: data.motion.positions,
                 skeleton: { ...sk, sides: rig.sides, head: rig.head }, bvh, rig: data.rig || null,
                 sourceFrames: data.frames, sourceFps: data.fps, joints: sk.names.length };
  posing.joint = -1;
  jointChoices();
  $("clip-select").value = id;
  if (!keep) {
    state.keys = [];
    state.useClip = true;
    state.mode = "edit";
    state.frame = 0;
    $("length").value = Math.min(state.clip.frames, state.info.model.window);
  }
  $("clip-info").textContent = `${data.frames} frames at ${data.fps} fps (${data.duration_s.toFixed(2)} s) = `
    + `${state.clip.frames} frames at the model's ${modelFps} fps` + rigNote(data);
  const dl = $("download-fps");
  dl.innerHTML = "";
  dl.add(new Option(`the clip's ${data.fps} fps`, String(data.fps)));
  if (data.fps !== 15) dl.add(new Option("15 fps", "15"));
  if (data.fps !== modelFps && modelFps !== 15) dl.add(new Option(`the model's ${modelFps} fps`, String(modelFps)));
  viewer.setUp(bvh.up);
  viewer.frameScene(state.clip.positions, state.clip.skeleton);
  // stitching joins clips of one rig: clips with another joint count are not offered
  for (const o of $("stitch-select").options) {
    const c = state.clips.find((x) => x.id === o.value);
    o.disabled = !c || !c.maps_onto_model || c.joints !== state.clip.joints;
  }
  const other = state.clips.find((c) => c.maps_onto_model && c.id !== id && c.joints === state.clip.joints);
  const chosen = $("stitch-select").selectedOptions[0];
  if (($("stitch-select").value === id || !chosen || chosen.disabled) && other) $("stitch-select").value = other.id;
  keysChanged();
  status(`loaded ${data.name}`);
}

async function switchClip(id) {
  if (state.keys.length && !window.confirm(`Open ${id}? The ${state.keys.length} key pose`
      + `${state.keys.length > 1 ? "s" : ""} of this shot are dropped (Ctrl+Z brings them back).`)) {
    $("clip-select").value = state.clip.id;
    return status("kept the shot");
  }
  await loadClip(id);
  history.commit(`open ${id}`);
}

async function uploadFile(file) {
  const limit = state.info.limits.upload_bytes;
  const tooBig = (n) => `${file.name}: ${(n / 1e6).toFixed(1)} MB, more than the ${(limit / 1e6).toFixed(1)} MB this `
    + "server accepts (kinetween serve --max-upload-mb); nothing was sent";
  if (file.size > limit) throw new Error(tooBig(file.size));
  const text = await file.text();
  const body = JSON.stringify({ name: file.name, bvh: text });
  const size = new Blob([body]).size;
  if (size > limit) throw new Error(tooBig(size));
  const clip = await api.upload(body);
  if (!clip.maps_onto_model) {  // a rig the model cannot take: the server's reason, and nothing kept
    await api.remove(clip.id);
    throw new Error(`${file.name}: not the model's skeleton, and it does not map onto the model's body: `
                    + clip.rig_error);
  }
  state.upload = { id: clip.id, name: file.name, text: text.length < 2e6 ? text : null };
  await refreshClips(clip.id);
  if (state.keys.length && !window.confirm(`Open ${file.name}? The ${state.keys.length} key poses of this shot `
      + "are dropped (Ctrl+Z brings them back).")) return status(`uploaded ${file.name}; kept the shot`);
  await loadClip(clip.id);
  history.commit(`open ${file.name}`);
}

async function loadPath(id) {
  state.path = null;
  if (id) {
    const data = await api.clip(id, state.info.model.fps);
    const j = data.skeleton.trajectory_joint;
    state.path = { id, name: data.name, xz: data.motion.positions.map((pose) => {
      const p = viewer.upright(pose[j]);  // on the ground as shown (a Z-up file's x, y)
      return [p.x, p.z];
    }) };
  }
  rebuildScene();
  status(state.path ? `the root will follow the path of ${state.path.name} (${state.path.xz.length} frames)`
                    : "no root path");
}

// --- undo, saved work ------------------------------------------------------------------------------------

function settings() {
  return Object.fromEntries(SETTINGS.map((id) => [id, $(id).type === "checkbox" ? $(id).checked : $(id).value]));
}

function capture() {
  return { clip: state.clip ? state.clip.id : null, useClip: state.useClip, path: state.path ? state.path.id : "",
           keys: state.keys.map(({ at, src, values, posed, groups }) => ({ at, src, values, posed, groups })),
           settings: settings() };
}

async function restore(doc) {
  if (doc.clip && (!state.clip || state.clip.id !== doc.clip)) await loadClip(doc.clip);
  for (const [id, v] of Object.entries(doc.settings || {})) {
    if (!$(id)) continue;
    if ($(id).type === "checkbox") $(id).checked = v;
    else if (id !== "download-fps" || [...$(id).options].some((o) => o.value === v)) $(id).value = v;
  }
  viewer.setOnion($("onion").checked);
  state.useClip = doc.useClip !== false;
  state.keys = doc.keys.map((k) => ({ ...k }));
  if ((doc.path || "") !== (state.path ? state.path.id : "")) {
    $("path-select").value = doc.path || "";
    await loadPath(doc.path || "");
  }
  if (state.mode !== "edit" && !state.result) state.mode = "edit";
  keysChanged();
}

function persist() {
  if (!state.clip) return;
  const ok = save({ doc: capture(), frame: state.frame, upload: state.upload, mode: state.mode,
                    selected: state.selected, result: state.result });
  $("saved").textContent = ok ? "saved" : "saved (the result is too large to keep)";
}

async function restoreSaved(saved) {
  // The work of the last visit: its clip (uploaded again when the server no longer has it), keys and result.
  const doc = saved.doc;
  if (doc.clip && !state.clips.some((c) => c.id === doc.clip)) {
    if (!saved.upload || !saved.upload.text) {
      throw new Error(`the saved shot's clip ${doc.clip} is gone from the server`);
    }
    const clip = await api.upload({ name: saved.upload.name, bvh: saved.upload.text });
    state.upload = { ...saved.upload, id: clip.id };
    await refreshClips(clip.id);
    doc.clip = clip.id;
  } else if (saved.upload) {
    state.upload = saved.upload;
  }
  await restore(doc);
  if (saved.result) {
    R.show(state, saved.result, { silent: true });
    state.mode = saved.mode === "edit" ? "edit" : saved.result.kind;
    state.selected = Math.min(saved.selected || 0, saved.result.motions.length - 1);
    R.variantButtons(state, rebuildScene);
    $("back").disabled = false;
  }
  state.frame = saved.frame || 0;
  rebuildScene();
  status(`restored the saved shot: ${state.keys.length} key pose${state.keys.length === 1 ? "" : "s"} on `
         + `${state.clip.name}${saved.result ? ", with its result" : ""}`);
}

export { state, setFrame, shownFrames, status, guarded, history, keyOnScreen, deleteKeys, poseEdit, posing,
         restAt, valuesOnScreen, rebuildScene, switchClip, uploadFile, loadClip, loadPath, refreshClips, restoreSaved,
         buildGroupBoxes, keysChanged, persist, fps, edit, mirrorPose, timeline, viewer, load, moveNote,
         drawnSkeleton };
