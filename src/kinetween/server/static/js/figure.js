// A figure you can read: bones as solid rods with round joints, a head, the left side blue and the right side
// orange (centre joints in the figure's own colour); joints are pickable (userData.joint on every mesh).

import * as THREE from "three";

export const LEFT = 0x2a6df4, RIGHT = 0xf07a1a;
const UP = new THREE.Vector3(0, 1, 0);
const rod = new THREE.CylinderGeometry(1, 1, 1, 12, 1);
const ball = new THREE.SphereGeometry(1, 16, 12);

export function sideOf(name) {
  if (/(_|\.)L$|Left/i.test(name) && !/(_|\.)R$/.test(name)) return "left";
  if (/(_|\.)R$|Right/i.test(name)) return "right";
  return "centre";
}

export class Figure {
  // skeleton: {names, parents, trajectory_joint}; size: the figure's height (radii follow it); color: the centre
  // colour; sided: left/right colours; opacity < 1: a ghost (not pickable).
  constructor(skeleton, { size, color, opacity = 1, sided = true }) {
    this.parents = skeleton.parents;
    this.names = skeleton.names || this.parents.map((_, j) => `joint ${j}`);
    this.first = skeleton.trajectory_joint || 0;
    this.joints = this.parents.map((_, j) => j).filter((j) => j >= this.first);
    this.group = new THREE.Group();
    this.offset = new THREE.Vector3();
    const transparent = opacity < 1;
    const material = (c) => new THREE.MeshLambertMaterial({ color: c, transparent, opacity, depthWrite: !transparent });
    this.materials = { centre: material(color), left: material(sided ? LEFT : color),
                       right: material(sided ? RIGHT : color) };
    this.selectedMaterial = material(0xffd400);
    const r = size / 55;
    this.radius = r;
    this.bones = [];
    this.balls = [];
    for (const j of this.joints) {
      const side = sideOf(this.names[j]);
      const b = new THREE.Mesh(ball, this.materials[side]);
      b.scale.setScalar(r * 1.35);
      b.userData.joint = j;
      this.balls[j] = b;
      this.group.add(b);
      const p = this.parents[j];
      if (p >= this.first) {
        // a bone is turned by its parent joint: picking it picks the parent
        const m = new THREE.Mesh(rod, this.materials[sideOf(this.names[j]) === "centre" ? "centre" : side]);
        m.userData.joint = p;
        m.userData.child = j;
        this.bones.push(m);
        this.group.add(m);
      }
    }
    this.headJoint = this.names.findIndex((n) => /^head$/i.test(n));
    if (this.headJoint < 0) this.headJoint = this.names.findIndex((n) => /head/i.test(n));
    if (this.headJoint >= this.first) {
      this.head = new THREE.Mesh(ball, this.materials.centre);
      this.head.scale.set(size * 0.055, size * 0.068, size * 0.055);
      this.head.userData.joint = this.headJoint;
      this.group.add(this.head);
    }
    this.selected = -1;
  }

  setPose(pose) {
    const v = (j) => new THREE.Vector3(...pose[j]).add(this.offset);
    for (const j of this.joints) this.balls[j].position.copy(v(j));
    for (const m of this.bones) {
      const a = v(m.userData.joint), b = v(m.userData.child), d = b.clone().sub(a), len = d.length();
      m.visible = len > this.radius * 0.2;
      if (!m.visible) continue;
      m.position.copy(a).add(b).multiplyScalar(0.5);
      m.quaternion.setFromUnitVectors(UP, d.divideScalar(len));
      m.scale.set(this.radius, len, this.radius);
    }
    if (this.head) {
      const h = v(this.headJoint), p = this.parents[this.headJoint];
      const up = p >= this.first ? h.clone().sub(v(p)) : UP.clone();
      if (up.lengthSq() < 1e-12) up.copy(UP);
      up.normalize();
      this.head.position.copy(h).add(up.clone().multiplyScalar(this.head.scale.y * 0.9));
      this.head.quaternion.setFromUnitVectors(UP, up);
    }
  }

  select(j) {
    // Joint j drawn in yellow (its ball and the bones it turns); -1: none.
    const restore = (mesh) => { mesh.material = this.materials[mesh.userData.side || "centre"]; };
    for (const m of [...this.balls.filter(Boolean), ...this.bones]) {
      if (m.userData.side === undefined) {
        const j2 = m.userData.child !== undefined ? m.userData.child : m.userData.joint;
        m.userData.side = sideOf(this.names[j2]);
      }
      restore(m);
    }
    this.selected = j;
    if (j < 0) return;
    if (this.balls[j]) this.balls[j].material = this.selectedMaterial;
    for (const m of this.bones) if (m.userData.joint === j) m.material = this.selectedMaterial;
  }

  setColor(color) {
    this.materials.centre.color.set(color);
  }

  pickables() {
    return [...this.balls.filter(Boolean), ...this.bones, ...(this.head ? [this.head] : [])];
  }

  dispose() {
    for (const m of [...Object.values(this.materials), this.selectedMaterial]) m.dispose();
  }
}
