// BVH in the browser: read a file's hierarchy and frames, forward kinematics (a frame of channel values -> world
// joint positions and rotations, as the server's global_positions), write key poses back as a BVH on the same
// hierarchy, and the pose edits of the editor (rotate a joint, move the root, two-bone IK, mirror left/right).

import * as THREE from "three";

const AXES = { X: new THREE.Vector3(1, 0, 0), Y: new THREE.Vector3(0, 1, 0), Z: new THREE.Vector3(0, 0, 1) };

export function parseBVH(text, label = "BVH") {
  // -> {header (the text up to MOTION, kept verbatim for writing), names, parents, offsets, channels: per joint
  // [{index, kind: "position"|"rotation", axis}], order (per joint, the rotation axes as "ZXY"), frameTime,
  // frames: [[values...]]}. End sites are not joints (as the server's Motion).
  const at = text.search(/^\s*MOTION\s*$/m);
  if (at < 0) throw new Error(`${label}: no MOTION section`);
  const header = text.slice(0, at).replace(/\s+$/, "") + "\n";
  const tokens = header.split(/\s+/).filter(Boolean);
  const names = [], parents = [], offsets = [], channels = [], order = [];
  const stack = [];
  let count = 0, endSite = 0, i = 0;
  while (i < tokens.length) {
    const t = tokens[i++];
    if (t === "ROOT" || t === "JOINT") {
      names.push(tokens[i++]);
      parents.push(stack.length ? stack[stack.length - 1] : -1);
      offsets.push([0, 0, 0]);
      channels.push([]);
      order.push("");
      stack.push(names.length - 1);
      i++;  // {
    } else if (t === "End") {
      endSite++;
      i += 2;  // Site {
    } else if (t === "OFFSET") {
      const v = [Number(tokens[i]), Number(tokens[i + 1]), Number(tokens[i + 2])];
      i += 3;
      if (!endSite) offsets[stack[stack.length - 1]] = v;
    } else if (t === "CHANNELS") {
      const n = Number(tokens[i++]), j = stack[stack.length - 1];
      for (let k = 0; k < n; k++) {
        const name = tokens[i++], axis = name[0].toUpperCase();
        const kind = /position/i.test(name) ? "position" : "rotation";
        channels[j].push({ index: count++, kind, axis });
        if (kind === "rotation") order[j] += axis;
      }
    } else if (t === "}") {
      if (endSite) endSite--;
      else stack.pop();
    }
  }
  const body = text.slice(at).split(/\r?\n/).map((l) => l.trim());
  const timeLine = body.find((l) => /^Frame Time:/i.test(l));
  const frameTime = timeLine ? Number(timeLine.split(":")[1]) : 1 / 30;
  const start = body.findIndex((l) => /^Frame Time:/i.test(l)) + 1;
  const frames = body.slice(start).filter(Boolean).map((l) => l.split(/\s+/).map(Number));
  const bad = frames.findIndex((f) => f.length !== count || f.some((v) => !Number.isFinite(v)));
  if (bad >= 0) throw new Error(`${label}: frame ${bad} has ${frames[bad].length} values, expected ${count}`);
  return { header, names, parents, offsets, channels, order, frameTime, frames, channelCount: count };
}

export function writeBVH(bvh, frames, frameTime = bvh.frameTime) {
  // A BVH on `bvh`'s hierarchy with these frames of channel values.
  const rows = frames.map((f) => f.map((v) => Number(v.toFixed(6))).join(" "));
  return `${bvh.header}MOTION\nFrames: ${frames.length}\nFrame Time: ${frameTime.toFixed(7)}\n${rows.join("\n")}\n`;
}

// --- forward kinematics ------------------------------------------------------------------------------------

function localRotation(bvh, values, j) {
  const q = new THREE.Quaternion(), step = new THREE.Quaternion();
  for (const c of bvh.channels[j]) {
    if (c.kind !== "rotation") continue;
    q.multiply(step.setFromAxisAngle(AXES[c.axis], THREE.MathUtils.degToRad(values[c.index])));
  }
  return q;
}

function localPosition(bvh, values, j) {
  // Position channels replace the offset (as the server reads BVH); a joint without them sits at its offset.
  const p = new THREE.Vector3(...bvh.offsets[j]), pos = bvh.channels[j].filter((c) => c.kind === "position");
  for (const c of pos) p.setComponent("XYZ".indexOf(c.axis), values[c.index]);
  return p;
}

export function forward(bvh, values) {
  // -> {positions: [[x, y, z]] per joint, rotations: [THREE.Quaternion] world rotation per joint}
  const positions = [], rotations = [], world = [];
  bvh.names.forEach((_, j) => {
    const local = new THREE.Matrix4().compose(localPosition(bvh, values, j), localRotation(bvh, values, j),
                                              new THREE.Vector3(1, 1, 1));
    const p = bvh.parents[j];
    world[j] = p < 0 ? local : world[p].clone().multiply(local);
    const pos = new THREE.Vector3(), rot = new THREE.Quaternion(), scale = new THREE.Vector3();
    world[j].decompose(pos, rot, scale);
    positions.push([pos.x, pos.y, pos.z]);
    rotations.push(rot);
  });
  return { positions, rotations, world };
}

export function positionsOf(bvh, values) {
  return forward(bvh, values).positions;
}

export function restValues(bvh, like) {
  // Zero rotations, each joint's position channels as in `like` (a frame) or at its offset.
  const values = new Array(bvh.channelCount).fill(0);
  bvh.channels.forEach((cs, j) => cs.forEach((c) => {
    if (c.kind === "position") values[c.index] = like ? like[c.index] : bvh.offsets[j]["XYZ".indexOf(c.axis)];
  }));
  return values;
}

// --- edits (each returns a new frame of values) -------------------------------------------------------------

function setLocalRotation(bvh, values, j, q) {
  const order = bvh.order[j];
  if (order.length !== 3) return;  // a joint without three rotation channels cannot take an arbitrary rotation
  const e = new THREE.Euler().setFromQuaternion(q, order);
  for (const c of bvh.channels[j]) {
    if (c.kind === "rotation") values[c.index] = THREE.MathUtils.radToDeg(e[c.axis.toLowerCase()]);
  }
}

export function withWorldRotation(bvh, values, j, worldQ) {
  // The pose with joint j turned to the world rotation worldQ (its parent's rotation kept).
  const out = values.slice(), fk = forward(bvh, values), p = bvh.parents[j];
  const parent = p < 0 ? new THREE.Quaternion() : fk.rotations[p];
  setLocalRotation(bvh, out, j, parent.clone().invert().multiply(worldQ));
  return out;
}

export function withWorldPosition(bvh, values, j, worldP) {
  // The pose with joint j (one with position channels: the root) moved to the world point worldP.
  const out = values.slice(), fk = forward(bvh, values), p = bvh.parents[j];
  const local = new THREE.Vector3(...worldP);
  if (p >= 0) local.applyMatrix4(fk.world[p].clone().invert());
  for (const c of bvh.channels[j]) {
    if (c.kind === "position") out[c.index] = local.getComponent("XYZ".indexOf(c.axis));
  }
  return out;
}

export function limbOf(bvh, j) {
  // A two-bone chain ending at joint j (a hand or a foot): [top, mid, end], or null. On a rig with its mapping
  // (bvh.rig, rig.js) the chain is the mapped upper and lower arm or leg, whatever lies between; without, a
  // joint named hand / foot and its parent and grandparent.
  if (bvh.rig) return bvh.rig.limbs[j] || null;
  if (!/hand|foot|wrist|ankle/i.test(bvh.names[j])) return null;
  const mid = bvh.parents[j], top = mid >= 0 ? bvh.parents[mid] : -1;
  return top >= 0 ? [top, mid, j] : null;
}

export function solveTwoBone(bvh, values, end, target) {
  // Analytic two-bone IK: the chain's end on `target` (a world point) where it can reach, the knee or elbow
  // kept in its current bend plane, the end's world rotation kept (a planted foot stays flat).
  const chain = limbOf(bvh, end);
  if (!chain) return values;
  const [top, mid] = chain;
  const fk = forward(bvh, values);
  const v = (j) => new THREE.Vector3(...fk.positions[j]);
  const a = v(top), b = v(mid), c = v(end), t = new THREE.Vector3(...target);
  const l1 = b.distanceTo(a), l2 = c.distanceTo(b);
  const toT = t.clone().sub(a);
  const d = Math.min(Math.max(toT.length(), Math.abs(l1 - l2) + 1e-4), l1 + l2 - 1e-4);
  const dir = toT.lengthSq() > 1e-12 ? toT.normalize() : c.clone().sub(a).normalize();
  // the bend plane: the current knee's offset from the top-to-target line
  let bend = b.clone().sub(a);
  bend.sub(dir.clone().multiplyScalar(bend.dot(dir)));
  if (bend.lengthSq() < 1e-10) bend = new THREE.Vector3(0, 0, 1).cross(dir).cross(dir).negate();
  bend.normalize();
  const cosA = (l1 * l1 + d * d - l2 * l2) / (2 * l1 * d);
  const angle = Math.acos(Math.min(1, Math.max(-1, cosA)));
  const knee = a.clone().add(dir.clone().multiplyScalar(Math.cos(angle) * l1))
    .add(bend.multiplyScalar(Math.sin(angle) * l1));
  const goal = a.clone().add(dir.clone().multiplyScalar(d));
  const endRotation = fk.rotations[end].clone();
  let out = values;
  const turn = (j, from, to) => {
    const f = forward(bvh, out);
    const delta = new THREE.Quaternion().setFromUnitVectors(from.clone().normalize(), to.clone().normalize());
    out = withWorldRotation(bvh, out, j, delta.multiply(f.rotations[j]));
  };
  turn(top, b.clone().sub(a), knee.clone().sub(a));
  const f2 = forward(bvh, out);
  const b2 = new THREE.Vector3(...f2.positions[mid]), c2 = new THREE.Vector3(...f2.positions[end]);
  turn(mid, c2.clone().sub(b2), goal.clone().sub(b2));
  return withWorldRotation(bvh, out, end, endRotation);
}

export function mirrorIndex(names) {
  // For each joint, its left/right counterpart (itself for a centre joint): _L/_R, Left/Right, .L/.R names.
  const swap = (n) => n.replace(/(_|\.|\b)([LR])$/, (m, s, side) => s + (side === "L" ? "R" : "L"))
    .replace(/Left|Right/g, (m) => (m === "Left" ? "Right" : "Left"));
  return names.map((n) => {
    const k = names.indexOf(swap(n));
    return k >= 0 ? k : names.indexOf(n);
  });
}

function upOf(bvh) {
  // The file's up axis (bvh.up, found by rig.js from the clip), Y unless told.
  return new THREE.Vector3(...(bvh.up || [0, 1, 0])).normalize();
}

function swapOf(bvh) {
  return bvh.rig ? bvh.rig.swap : mirrorIndex(bvh.names);
}

function isLeftJoint(bvh, j) {
  return bvh.rig ? bvh.rig.sides[j] === "left" : /_L$|Left|\.L$/.test(bvh.names[j]);
}

function reflection(normal) {
  const n = normal.clone().normalize();
  return new THREE.Matrix4().set(
    1 - 2 * n.x * n.x, -2 * n.x * n.y, -2 * n.x * n.z, 0,
    -2 * n.y * n.x, 1 - 2 * n.y * n.y, -2 * n.y * n.z, 0,
    -2 * n.z * n.x, -2 * n.z * n.y, 1 - 2 * n.z * n.z, 0,
    0, 0, 0, 1);
}

function lateral(bvh, positions, swap) {
  // The figure's left-right axis: from the right to the left member of the first pair of mirrored joints.
  const j = swap.findIndex((k, i) => k !== i && isLeftJoint(bvh, i));
  if (j < 0) return new THREE.Vector3(1, 0, 0);
  const v = new THREE.Vector3(...positions[j]).sub(new THREE.Vector3(...positions[swap[j]])), up = upOf(bvh);
  v.sub(up.multiplyScalar(v.dot(up)));
  return v.lengthSq() > 1e-12 ? v.normalize() : new THREE.Vector3(1, 0, 0);
}

export function mirrorPose(bvh, values) {
  // Left and right swapped, mirrored about the figure's own middle plane: each joint's turn from a symmetric
  // reference pose D_j (world) becomes M D_swap(j) M_ref, with M the reflection about the pose's middle plane and
  // M_ref the reference's; the root stays where it is. The reference is the standing pose (standingPose): zero
  // rotations are not symmetric on every skeleton (this dataset's right limbs point the other way).
  const swap = swapOf(bvh);
  const rest = forward(bvh, standingPose(bvh, values)), pose = forward(bvh, values);
  const M = reflection(lateral(bvh, pose.positions, swap));
  const Mr = reflection(lateral(bvh, rest.positions, swap));
  const body = bvh.names.findIndex((n, j) => bvh.parents.filter((p) => p === j).length > 1);
  const above = (j) => j !== body && body >= 0 && isDescendant(bvh, body, j);  // a static joint_Root: kept
  const turned = bvh.names.map((_, j) => {
    if (above(j)) return pose.rotations[j].clone();
    const s = swap[j];
    const D = new THREE.Matrix4().makeRotationFromQuaternion(
      pose.rotations[s].clone().multiply(rest.rotations[s].clone().invert()));
    const mirrored = M.clone().multiply(D).multiply(Mr);
    const q = new THREE.Quaternion().setFromRotationMatrix(mirrored);
    return q.multiply(rest.rotations[j]);  // the new world rotation of joint j
  });
  const out = values.slice();
  bvh.names.forEach((_, j) => {
    if (above(j)) return;
    const p = bvh.parents[j];
    const parent = p < 0 ? new THREE.Quaternion() : turned[p];
    setLocalRotation(bvh, out, j, parent.clone().invert().multiply(turned[j]));
  });
  return out;
}

function boneTarget(name, left) {
  // The world direction of a joint's bone in the standing pose (facing +Z, Y up, the left side toward +X).
  const side = left === null ? 0 : left ? 1 : -1;
  if (/toe/i.test(name)) return new THREE.Vector3(0, 0, 1);
  if (/foot|ankle/i.test(name)) return new THREE.Vector3(0, -0.35, 1).normalize();
  if (/leg|thigh|shin|knee|calf/i.test(name)) return new THREE.Vector3(0, -1, 0);
  if (/shoulder|clavicle|collar/i.test(name)) return new THREE.Vector3(side, 0, 0);
  if (/arm|elbow|hand|wrist/i.test(name)) return new THREE.Vector3(side * 0.4, -1, 0).normalize();
  return new THREE.Vector3(0, 1, 0);
}

export function standingPose(bvh, like) {
  // A neutral standing pose (arms down and out, feet forward) on this skeleton, the root where it is in `like`
  // (a frame) and the feet on its ground: what "the rest pose" is for skeletons whose zero rotations lie flat.
  // The root turns the rest pose's up and left onto the world's; every other bone takes the least turn onto its
  // direction, so twists follow the rest pose. On a mapped rig (bvh.rig) each joint goes by the body joint it
  // stands for, and joints outside the body (fingers, props) keep their rest rotations.
  const names = bvh.names, swap = swapOf(bvh), rig = bvh.rig && bvh.rig.mapped ? bvh.rig : null;
  const what = (j) => (rig ? rig.body[j] : names[j]);
  const children = names.map((_, j) => names.map((__, c) => c).filter((c) => bvh.parents[c] === j));
  const primary = (j) => children[j].find((c) => /spine|chest|neck|head/i.test(what(c) || ""))
    ?? (rig && children[j].find((c) => rig.body[c] && rig.body[c] !== rig.body[j]))
    ?? (rig && children[j].find((c) => rig.body[c])) ?? children[j][0];
  const isLeft = (j) => (swap[j] === j ? null : rig ? rig.sides[j] === "left" : /(_|\.)L$|Left/.test(names[j]));
  const Y = upOf(bvh), toFile = new THREE.Quaternion().setFromUnitVectors(new THREE.Vector3(0, 1, 0), Y);
  const X = new THREE.Vector3(1, 0, 0).applyQuaternion(toFile);  // the left side as shown, in the file's axes
  let values = restValues(bvh, like);
  const root = rig && rig.body.indexOf("Hips") >= 0 ? rig.body.indexOf("Hips")
    : names.findIndex((n, j) => children[j].length > 1);
  if (root < 0) return values;
  const rest = forward(bvh, values).positions;
  const v = (p, a, b) => new THREE.Vector3(...p[b]).sub(new THREE.Vector3(...p[a]));
  const up = v(rest, root, primary(root)).normalize();
  const legL = names.findIndex((n, j) => bvh.parents[j] === root && isLeft(j) === true);
  let leftRest = legL >= 0 ? v(rest, swap[legL], legL) : new THREE.Vector3(1, 0, 0);
  leftRest.sub(up.clone().multiplyScalar(leftRest.dot(up))).normalize();
  const basis = (u, l) => new THREE.Matrix4().makeBasis(l, u, new THREE.Vector3().crossVectors(l, u));
  const turn = new THREE.Quaternion().setFromRotationMatrix(
    basis(Y.clone(), X.clone()).multiply(basis(up, leftRest).invert()));
  values = withWorldRotation(bvh, values, root, turn.multiply(forward(bvh, values).rotations[root]));
  names.forEach((_, j) => {
    if (j === root || bvh.parents[j] < 0 || !children[j].length || bvh.order[j].length !== 3) return;
    if (!isDescendant(bvh, j, root) || !what(j)) return;
    // of several joints of a limb on one body joint (a hip offset before the thigh) the last one along the chain
    // takes the body bone's direction, the ones before it keep their rest turn (the hips stay apart); every joint of
    // a split spine or neck points up
    if (rig && rig.body[primary(j)] === rig.body[j] && rig.sides[j] !== "centre") return;
    const fk = forward(bvh, values), bone = v(fk.positions, j, primary(j));
    if (bone.lengthSq() < 1e-10) return;
    const target = boneTarget(what(j), isLeft(j)).applyQuaternion(toFile);
    const delta = new THREE.Quaternion().setFromUnitVectors(bone.normalize(), target);
    values = withWorldRotation(bvh, values, j, delta.multiply(fk.rotations[j]));
    // a joint with a left and a right child (the chest): turned about its bone until they are level left-right
    const pair = children[j].find((c) => swap[c] !== c && isLeft(c));
    if (pair === undefined) return;
    const f2 = forward(bvh, values), across = (x) => x.sub(target.clone().multiplyScalar(x.dot(target)));
    const lat = across(v(f2.positions, swap[pair], pair)), want = across(X.clone());
    if (lat.lengthSq() < 1e-10 || want.lengthSq() < 1e-10) return;
    lat.normalize();
    want.normalize();
    const twist = lat.dot(want) < -0.9999 ? new THREE.Quaternion().setFromAxisAngle(target, Math.PI)
      : new THREE.Quaternion().setFromUnitVectors(lat, want);
    values = withWorldRotation(bvh, values, j, twist.multiply(f2.rotations[j]));
  });
  // the lowest joint on the ground of `like`
  const height = (p) => new THREE.Vector3(...p).dot(Y);
  const ground = Math.min(...forward(bvh, like).positions.map(height));
  const low = Math.min(...forward(bvh, values).positions.map(height));
  const at = new THREE.Vector3(...forward(bvh, values).positions[root]).add(Y.clone().multiplyScalar(ground - low));
  return withWorldPosition(bvh, values, root, [at.x, at.y, at.z]);
}

function isDescendant(bvh, j, of) {
  for (let p = j; p >= 0; p = bvh.parents[p]) if (p === of) return true;
  return false;
}
