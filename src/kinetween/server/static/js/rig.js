// The user's rig as the editor needs it, whatever its joints are called and however many it has: the body joint
// each joint stands for, its side (left, right or centre: the figure's colours), its left/right counterpart (to
// mirror a pose), the two-bone limbs of hands and feet (IK) and the head. Found from the server's mapping of the
// clip onto the model's body (GET /api/clips/ID: `rig`, as `kinetween map` prints it); from the joint names where
// there is none. Joints outside the body (fingers, props) take their side from their name, else from the nearest
// mapped joint above them, and their counterpart from their name, else from the same place under the
// counterpart of that joint.

const LIMBS = [["UpperArm", "LowerArm", "Hand"], ["UpperLeg", "LowerLeg", "Foot"]];

export function sideOfName(name) {
  // "left" / "right" / "centre" from a joint's name: _L / .L / _l / Left, and _R / .R / _r / Right
  if (/(_|\.)L$|Left/i.test(name) && !/(_|\.)R$/i.test(name)) return "left";
  if (/(_|\.)R$|Right/i.test(name)) return "right";
  return "centre";
}

export function swapName(name) {
  // The name of a joint's counterpart on the other side (the name itself when it names no side).
  return name.replace(/(_|\.|\b)([LRlr])$/, (m, s, side) => s + ({ L: "R", R: "L", l: "r", r: "l" })[side])
    .replace(/Left|Right|left|right|LEFT|RIGHT/g, (m) => ({ Left: "Right", Right: "Left", left: "right",
                                                             right: "left", LEFT: "RIGHT", RIGHT: "LEFT" })[m]);
}

const isBelow = (parents, j, above) => {
  for (let p = parents[j]; p >= 0; p = parents[p]) if (p === above) return true;
  return false;
};

export function rigOf(names, parents, mapping = null) {
  // -> {body: [body joint name or null], sides: ["left"|"right"|"centre"], swap: [counterpart index],
  //     limbs: {end joint: [top, mid, end]}, head: index or -1, mapped: whether a mapping gave it}
  const index = new Map(names.map((n, j) => [n, j]));
  const groups = {};  // body joint -> rig joint indices
  if (mapping && mapping.body) {
    for (const [b, g] of Object.entries(mapping.body)) {
      const js = g.map((n) => index.get(n)).filter((j) => j !== undefined);
      if (js.length) groups[b] = js;
    }
  }
  const mapped = Object.keys(groups).length > 0;
  const body = names.map(() => null), place = names.map(() => 0);
  for (const [b, js] of Object.entries(groups)) js.forEach((j, i) => { body[j] = b; place[j] = i; });
  const bodySide = (b) => (/_L$/.test(b) ? "left" : /_R$/.test(b) ? "right" : "centre");

  const sides = names.map((n, j) => {
    if (body[j]) return bodySide(body[j]);
    const own = sideOfName(n);
    if (own !== "centre" || !mapped) return own;
    for (let p = parents[j]; p >= 0; p = parents[p]) if (body[p]) return bodySide(body[p]);
    return "centre";
  });

  const children = names.map(() => []);
  parents.forEach((p, j) => { if (p >= 0) children[p].push(j); });
  const swap = names.map((n, j) => {
    if (body[j]) {
      const other = groups[swapName(body[j])];
      if (other && place[j] < other.length && (other.length === groups[body[j]].length || place[j] === 0)) {
        return other[place[j]];
      }
    }
    const byName = index.get(swapName(n));
    if (byName !== undefined) return byName;
    return j;
  });
  // joints outside the body with no counterpart by name: the same child path under the counterpart above them
  names.forEach((n, j) => {
    if (body[j] || swap[j] !== j || !mapped) return;
    const path = [];
    let a = j;
    while (a >= 0 && !body[a]) {
      path.push(parents[a] >= 0 ? children[parents[a]].indexOf(a) : -1);
      a = parents[a];
    }
    if (a < 0 || swap[a] === a) return;
    let k = swap[a];
    for (const i of path.reverse()) {
      k = i >= 0 && children[k] && children[k][i] !== undefined ? children[k][i] : -1;
      if (k < 0) return;
    }
    if (!body[k]) swap[j] = k;
  });

  const limbs = {};
  if (mapped) {
    for (const s of ["L", "R"]) {
      for (const [top, mid, end] of LIMBS) {
        const [a, b, c] = [groups[`${top}_${s}`], groups[`${mid}_${s}`], groups[`${end}_${s}`]];
        if (!a || !b || !c) continue;
        // each bone bends at the last joint of its group above the next (a hip offset or a collar before the
        // thigh, a twist bone beside the arm are not the joint that bends)
        const last = (g, next) => g.filter((j) => isBelow(parents, next, j)).pop();
        const e = c[0], m = last(b, e), t = m === undefined ? undefined : last(a, m);
        if (t !== undefined) limbs[e] = [t, m, e];
      }
    }
  } else {
    names.forEach((n, j) => {  // a hand or a foot by its name (not a finger or a toe under it)
      if (!/hand|foot|wrist|ankle/i.test(n) || /index|thumb|middle|ring|pinky|finger|toe/i.test(n)) return;
      const mid = parents[j], top = mid >= 0 ? parents[mid] : -1;
      if (top >= 0) limbs[j] = [top, mid, j];
    });
  }

  let head = groups.Head ? groups.Head[0] : names.findIndex((n) => /^head$/i.test(n));
  if (head < 0) head = names.findIndex((n) => /head/i.test(n) && !/end|top|site/i.test(n));
  return { body, sides, swap, limbs, head, mapped };
}

export function label(rig, names, j) {
  // What a joint is for the standing pose's bone directions: its body joint, or its own name without a mapping
  // (null: a joint outside the mapped body, kept as it rests).
  if (!rig || !rig.mapped) return names[j];
  return rig.body[j];
}

export function upOf(positions, rig, trajectory = 0) {
  // The file's up axis ([x, y, z], a world axis): hips to head over the frames (the median), snapped to the
  // nearest axis, as the server finds it (data.reference_pose.world_up); Y where there is no head.
  const hips = rig.body.indexOf("Hips") >= 0 ? rig.body.indexOf("Hips") : trajectory;
  if (rig.head < 0 || !positions.length) return [0, 1, 0];
  const median = (xs) => xs.slice().sort((a, b) => a - b)[Math.floor(xs.length / 2)];
  const d = [0, 1, 2].map((k) => median(positions.map((p) => p[rig.head][k] - p[hips][k])));
  const k = [0, 1, 2].reduce((a, b) => (Math.abs(d[b]) > Math.abs(d[a]) ? b : a), 0);
  const up = [0, 0, 0];
  up[k] = d[k] < 0 ? -1 : 1;
  return up;
}

export function ikJoints(rig) {
  return Object.keys(rig.limbs).map(Number);
}

export function moveNote(names, j, rig) {
  // Why joint j does not move: move is for the root, and by IK for the hands and feet of the rig's mapping (the
  // limbs rigOf finds: upper and lower arm or leg, hand or foot).
  const ik = rig ? ikJoints(rig).map((k) => names[k]) : [];
  return `${j >= 0 ? `${names[j]}: ` : ""}move works on the root${ik.length ? ` and, by IK, on ${ik.join(", ")}`
    : " only (the rig's mapping has no upper and lower arm or leg to bend: IK is off)"}; other joints rotate (R)`;
}

export function rigNote(data) {
  // What the editor does with another rig (GET /api/clips/ID's answer): which of its joints carry the model's motion
  // and which follow the keys, and what was doubtful in its mapping.
  if (!data.rig || data.matches_model) return "";
  const sk = data.skeleton, outside = data.rig.unmapped.filter((n) => sk.names.indexOf(n) >= sk.trajectory_joint);
  const list = outside.length > 4 ? `${outside.slice(0, 4).join(", ")}, …` : outside.join(", ");
  return `; its own rig of ${sk.names.length} joints, mapped onto the model's body`
    + (outside.length ? `; ${outside.length} outside it (${list}) are interpolated between the key poses` : "")
    + (data.rig.notes.length ? `; doubtful: ${data.rig.notes.join("; ")}` : "");
}
