// The clips: the server's list in the clip, stitch and path menus (clips of a rig the model cannot take are
// offered disabled), opening one (its pose data at the model's frame rate, its rig, the download rates), uploading
// a BVH within the server's limit, and the clip whose root path a shot follows.

import { api } from "./api.js";
import { parseBVH } from "./bvh.js";
import { history, jointChoices, keysChanged, posing, rebuildScene, state, status, viewer } from "./main.js";
import { rigNote, rigOf, upOf } from "./rig.js";

const $ = (id) => document.getElementById(id);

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

export { loadClip, loadPath, refreshClips, switchClip, uploadFile };
