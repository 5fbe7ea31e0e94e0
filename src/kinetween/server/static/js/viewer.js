// The 3D view: stick figures (bones as lines, joints as points) over a ground grid, an orbit camera that can
// follow the figure. Positions come from the server as (frames, joints, 3) arrays in the file's units, Y up.

import * as THREE from "three";
import { OrbitControls } from "/static/vendor/three/OrbitControls.js";

class StickFigure {
  // One skeleton ({parents, trajectory_joint}) drawn in one colour; setPose(frame) copies a frame of positions
  // into the line buffers. Joints above the trajectory joint (a static joint_Root on the ground) are left out.
  constructor(skeleton, color, opacity = 1) {
    this.parents = skeleton.parents;
    this.first = skeleton.trajectory_joint || 0;
    this.joints = this.parents.map((_, j) => j).filter((j) => j >= this.first);
    this.bones = this.joints.filter((j) => this.parents[j] >= this.first);
    this.linePos = new Float32Array(this.bones.length * 6);
    this.pointPos = new Float32Array(this.joints.length * 3);
    const transparent = opacity < 1;
    const lines = new THREE.BufferGeometry();
    lines.setAttribute("position", new THREE.BufferAttribute(this.linePos, 3));
    this.material = new THREE.LineBasicMaterial({ color, transparent, opacity });
    this.lines = new THREE.LineSegments(lines, this.material);
    const points = new THREE.BufferGeometry();
    points.setAttribute("position", new THREE.BufferAttribute(this.pointPos, 3));
    this.pointMaterial = new THREE.PointsMaterial({ color, size: 6, sizeAttenuation: false, transparent, opacity });
    this.points = new THREE.Points(points, this.pointMaterial);
    this.group = new THREE.Group();
    this.group.add(this.lines, this.points);
    this.baseColor = new THREE.Color(color);
  }

  setPose(pose) {
    this.joints.forEach((j, i) => this.pointPos.set(pose[j], i * 3));
    this.bones.forEach((j, i) => {
      this.linePos.set(pose[this.parents[j]], i * 6);
      this.linePos.set(pose[j], i * 6 + 3);
    });
    this.lines.geometry.attributes.position.needsUpdate = true;
    this.points.geometry.attributes.position.needsUpdate = true;
    this.lines.geometry.computeBoundingSphere();
    this.points.geometry.computeBoundingSphere();
  }

  setColor(color) {
    this.material.color.set(color);
    this.pointMaterial.color.set(color);
  }

  dispose() {
    this.lines.geometry.dispose();
    this.points.geometry.dispose();
    this.material.dispose();
    this.pointMaterial.dispose();
  }
}

function groundGrid(cell, cells, y) {
  // A grid of cells x cells squares on the ground plane, drawn one square side per segment: long lines that pass
  // behind the camera are clipped badly by some WebGL implementations (SwiftShader), short ones are not.
  const half = (cell * cells) / 2, points = [];
  for (let i = 0; i <= cells; i++) {
    for (let k = 0; k < cells; k++) {
      const a = -half + i * cell, b = -half + k * cell;
      points.push(a, y, b, a, y, b + cell, b, y, a, b + cell, y, a);
    }
  }
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.Float32BufferAttribute(points, 3));
  return new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ color: 0xb0b0b0 }));
}

export class Viewer {
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio);
    container.appendChild(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xeef0f3);
    this.camera = new THREE.PerspectiveCamera(45, 1, 1, 100000);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.enableDamping = false;
    this.controls.addEventListener("change", () => this.render());
    this.grid = null;
    this.figures = [];  // [{figure, positions}] drawn at the current frame
    this.ghosts = [];   // static figures (key poses)
    this.path = null;   // the root path on the ground (setPath)
    this.ground = 0;
    this.follow = true;
    this.lastRoot = null;
    this.resize();
    new ResizeObserver(() => this.resize()).observe(container);
  }

  resize() {
    const w = Math.max(this.container.clientWidth, 1), h = Math.max(this.container.clientHeight, 1);
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  frameScene(positions, skeleton) {
    // Grid and camera sized to the figure: its height at the first frame, whatever the file's units.
    this.lead = skeleton.trajectory_joint || 0;
    const pose = positions[0].slice(this.lead);
    const ys = pose.map((p) => p[1]);
    const height = Math.max(Math.max(...ys) - Math.min(...ys), 1e-3);
    const ground = Math.min(...positions.flatMap((f) => f.slice(this.lead).map((p) => p[1])));
    this.ground = ground + height / 500;  // a root path is drawn just above the grid
    if (this.grid) { this.scene.remove(this.grid); this.grid.geometry.dispose(); }
    this.grid = groundGrid(height / 2, 40, ground);
    this.scene.add(this.grid);
    this.camera.near = height / 100;
    this.camera.far = height * 200;
    this.camera.updateProjectionMatrix();
    const root = new THREE.Vector3(...pose[0]);
    this.controls.target.copy(root);
    this.camera.position.copy(root).add(new THREE.Vector3(height * 1.3, height * 0.45, height * 2.2));
    this.lastRoot = root.clone();
    this.controls.update();
  }

  setPath(xz, color = 0x059669) {
    // A root path ([[x, z], ...], one point per frame) as a line with a dot per frame on the ground; null: none.
    if (this.path) {
      this.scene.remove(this.path);
      this.path.children.forEach((c) => { c.geometry.dispose(); c.material.dispose(); });
      this.path = null;
    }
    if (xz && xz.length) {
      const points = new Float32Array(xz.flatMap(([x, z]) => [x, this.ground, z]));
      const geometry = () => new THREE.BufferGeometry().setAttribute("position", new THREE.BufferAttribute(points, 3));
      this.path = new THREE.Group();
      this.path.add(new THREE.Line(geometry(), new THREE.LineBasicMaterial({ color })),
                    new THREE.Points(geometry(), new THREE.PointsMaterial({ color, size: 4, sizeAttenuation: false })));
      this.scene.add(this.path);
    }
    this.render();
  }

  clear() {
    for (const f of [...this.figures.map((x) => x.figure), ...this.ghosts]) {
      this.scene.remove(f.group);
      f.dispose();
    }
    this.figures = [];
    this.ghosts = [];
  }

  addFigure(skeleton, positions, color, opacity = 1) {
    const figure = new StickFigure(skeleton, color, opacity);
    this.scene.add(figure.group);
    this.figures.push({ figure, positions, color });
    return figure;
  }

  addGhost(skeleton, pose, color, opacity = 0.25) {
    const figure = new StickFigure(skeleton, color, opacity);
    figure.setPose(pose);
    this.scene.add(figure.group);
    this.ghosts.push(figure);
  }

  show(frame, highlight) {
    // Each figure at `frame` (held at its last frame past its end); the first one leads the follow camera.
    for (const { figure, positions, color } of this.figures) {
      figure.setPose(positions[Math.min(frame, positions.length - 1)]);
      figure.setColor(highlight && color === this.figures[0].color ? 0xff7a00 : color);
    }
    if (this.follow && this.figures.length) {
      const lead = this.figures[0].positions;
      const root = new THREE.Vector3(...lead[Math.min(frame, lead.length - 1)][this.lead || 0]);
      if (this.lastRoot) {
        const delta = root.clone().sub(this.lastRoot);
        this.camera.position.add(delta);
        this.controls.target.add(delta);
      }
      this.lastRoot = root;
      this.controls.update();
    }
    this.render();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }
}
