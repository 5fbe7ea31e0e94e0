// The timeline: key poses in the upper lane, the playhead and a ruler of frames and seconds in the lower lane.
// Safe by construction: a click removes nothing. In the key lane a click on a key (within a few pixels, never
// more than half the gap to the next frame) selects it (shift adds to the selection) and moves the playhead to
// it; a click on an empty frame asks for a key there; a drag from a key moves the selected keys together; a drag
// from an empty frame selects a range of frames (the keys inside it too). The lower lane scrubs. The wheel
// zooms around the pointer, shift+wheel (or a sideways wheel) pans. A key with `groups` (some joint groups
// only) is drawn hollow; the loop range is a green bar.

const KEY_LANE = 0.5;  // the upper half of the canvas holds the keys
const GRAB_PX = 6;
const PAD = 10;

export class Timeline {
  constructor(canvas, { onScrub, onAdd, onSelect, onMoveKeys, onRange }) {
    Object.assign(this, { canvas, onScrub, onAdd, onSelect, onMoveKeys, onRange });
    this.frames = 1;
    this.fps = 15;
    this.current = 0;
    this.keys = [];          // [{src, at, groups}]
    this.selected = new Set();  // the `at` of the selected keys
    this.range = null;       // [first, last] selected frames, or null
    this.loop = null;        // [first, last] the playback loop, or null
    this.spans = [];         // [[first, last]] shaded ranges (stitched transitions)
    this.path = null;        // [first, last] frames a root path covers, or null
    this.editable = true;
    this.view = null;        // [first, last] frames shown (zoom and pan); null: all
    this.hover = null;       // {frame, key}
    this.drag = null;
    canvas.addEventListener("pointerdown", (e) => this.down(e));
    canvas.addEventListener("pointermove", (e) => this.moveTo(e));
    canvas.addEventListener("pointerup", (e) => this.up(e));
    canvas.addEventListener("pointerleave", () => { this.hover = null; this.draw(); });
    canvas.addEventListener("wheel", (e) => this.wheel(e), { passive: false });
    new ResizeObserver(() => this.draw()).observe(canvas);
  }

  set(props) {
    Object.assign(this, props);
    if (props.frames !== undefined && this.view && this.view[0] >= this.frames) this.view = null;
    this.draw();
  }

  span() {
    const [a, b] = this.view || [0, Math.max(this.frames - 1, 1)];
    return [a, Math.max(b, a + 1)];
  }

  x(frame) {
    const [a, b] = this.span(), w = this.canvas.clientWidth;
    return PAD + (w - 2 * PAD) * (frame - a) / (b - a);
  }

  pixelsPerFrame() {
    const [a, b] = this.span();
    return (this.canvas.clientWidth - 2 * PAD) / (b - a);
  }

  frameAt(clientX) {
    const rect = this.canvas.getBoundingClientRect(), [a, b] = this.span();
    const t = (clientX - rect.left - PAD) / Math.max(rect.width - 2 * PAD, 1);
    return Math.max(0, Math.min(this.frames - 1, Math.round(a + t * (b - a))));
  }

  keyAt(clientX) {
    // The key under the pointer: the nearest one within GRAB_PX and within 45% of a frame's width, or undefined.
    const rect = this.canvas.getBoundingClientRect();
    const reach = Math.min(GRAB_PX, Math.max(1.5, this.pixelsPerFrame() * 0.45));
    let best, bestD = Infinity;
    for (const k of this.keys) {
      const d = Math.abs(this.x(k.at) + rect.left - clientX);
      if (d <= reach && d < bestD) { best = k; bestD = d; }
    }
    return best;
  }

  zoom(factor, aroundFrame) {
    const [a, b] = this.span(), width = Math.min(Math.max((b - a) * factor, 8), Math.max(this.frames - 1, 8));
    const t = (aroundFrame - a) / (b - a);
    let na = aroundFrame - t * width;
    na = Math.max(0, Math.min(na, Math.max(this.frames - 1 - width, 0)));
    this.view = width >= this.frames - 1 ? null : [na, na + width];
    this.draw();
  }

  pan(frames) {
    if (!this.view) return;
    const [a, b] = this.view, width = b - a;
    const na = Math.max(0, Math.min(a + frames, this.frames - 1 - width));
    this.view = [na, na + width];
    this.draw();
  }

  wheel(e) {
    e.preventDefault();
    const rect = this.canvas.getBoundingClientRect(), [a, b] = this.span();
    const t = (e.clientX - rect.left - PAD) / Math.max(rect.width - 2 * PAD, 1);
    if (e.shiftKey || Math.abs(e.deltaX) > Math.abs(e.deltaY)) {
      this.pan(((e.deltaX || e.deltaY) > 0 ? 1 : -1) * (b - a) * 0.1);
    } else {
      this.zoom(e.deltaY > 0 ? 1.25 : 0.8, a + t * (b - a));
    }
  }

  down(e) {
    const rect = this.canvas.getBoundingClientRect();
    const inKeys = e.clientY - rect.top < rect.height * KEY_LANE;
    this.canvas.setPointerCapture(e.pointerId);
    const frame = this.frameAt(e.clientX);
    if (inKeys && this.editable) {
      const key = this.keyAt(e.clientX);
      if (key && !this.selected.has(key.at)) {
        this.selected = e.shiftKey ? new Set([...this.selected, key.at]) : new Set([key.at]);
      } else if (key && e.shiftKey) {
        this.selected.delete(key.at);
      }
      this.drag = { kind: key ? "keys" : "range", key, from: frame, delta: 0, moved: false };
      if (!key && !e.shiftKey) this.selected = new Set();
      this.draw();
    } else {
      this.drag = { kind: "scrub" };
      this.onScrub(frame);
    }
  }

  moveTo(e) {
    const frame = this.frameAt(e.clientX);
    this.hover = { frame, key: this.keyAt(e.clientX) };
    const drag = this.drag;
    if (!drag) return this.draw();
    if (drag.kind === "scrub") return this.onScrub(frame);
    if (frame !== drag.from) drag.moved = true;
    if (drag.kind === "keys" && drag.moved) {
      drag.delta = this.allowedDelta(frame - drag.from);
    } else if (drag.kind === "range" && drag.moved) {
      const r = [Math.min(drag.from, frame), Math.max(drag.from, frame)];
      this.range = r;
      this.selected = new Set(this.keys.filter((k) => k.at >= r[0] && k.at <= r[1]).map((k) => k.at));
    }
    this.draw();
  }

  allowedDelta(delta) {
    // The largest move toward `delta` that keeps the selected keys inside the timeline and off the others.
    const moving = this.keys.filter((k) => this.selected.has(k.at)).map((k) => k.at);
    const still = new Set(this.keys.filter((k) => !this.selected.has(k.at)).map((k) => k.at));
    const ok = (d) => moving.every((f) => f + d >= 0 && f + d < this.frames && !still.has(f + d));
    const step = delta > 0 ? -1 : 1;
    for (let d = delta; d !== 0; d += step) if (ok(d)) return d;
    return 0;
  }

  up() {
    const drag = this.drag;
    this.drag = null;
    if (!drag || drag.kind === "scrub") return;
    if (drag.kind === "keys") {
      if (drag.moved && drag.delta) {
        const frames = [...this.selected];
        this.selected = new Set(frames.map((f) => f + drag.delta));
        this.onMoveKeys(frames, drag.delta);
      } else if (!drag.moved) {
        this.onSelect(drag.key);
      }
    } else if (drag.kind === "range") {
      if (drag.moved) this.onRange(this.range);
      else {
        this.range = null;
        const there = this.keys.find((k) => k.at === drag.from);  // a frame with a key: select it, never replace it
        if (there) {
          this.selected = new Set([there.at]);
          this.onSelect(there);
        } else {
          this.onAdd(drag.from);
        }
      }
    }
    this.draw();
  }

  draw() {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, h = c.clientHeight;
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr);
      c.height = Math.round(h * dpr);
    }
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const lane = h * KEY_LANE, [v0, v1] = this.span();
    const visible = (f) => f >= v0 - 1 && f <= v1 + 1;
    g.fillStyle = this.editable ? "#fff4e6" : "#f0f0f0";
    g.fillRect(0, 0, w, lane);
    g.fillStyle = "rgba(42,109,244,0.15)";
    for (const [a, b] of this.spans) g.fillRect(this.x(a), lane, Math.max(this.x(b) - this.x(a), 2), h - lane);
    if (this.range) {
      const [a, b] = this.range;
      g.fillStyle = "rgba(42,109,244,0.18)";
      g.fillRect(this.x(a) - 2, 0, Math.max(this.x(b) - this.x(a), 0) + 4, h);
    }
    const ppf = this.pixelsPerFrame();
    const step = [1, 2, 5, 10, 15, 25, 30, 50, 100, 150, 250, 500, 1000, 2500].find((s) => ppf * s > 56) || 5000;
    g.font = "10px system-ui, sans-serif";
    for (let f = Math.max(0, Math.ceil(v0 / step) * step); f <= v1 && f < this.frames; f += step) {
      const x = this.x(f);
      g.strokeStyle = "#bbb";
      g.beginPath();
      g.moveTo(x, lane);
      g.lineTo(x, h);
      g.stroke();
      g.fillStyle = "#444";
      g.fillText(String(f), x + 2, h - 4);
      g.fillStyle = "#999";
      g.fillText(`${(f / this.fps).toFixed(2)}s`, x + 2, h - 15);
    }
    if (ppf >= 6) {  // a tick per frame when zoomed in
      g.strokeStyle = "#ddd";
      for (let f = Math.max(0, Math.ceil(v0)); f <= v1 && f < this.frames; f++) {
        g.beginPath(); g.moveTo(this.x(f), lane); g.lineTo(this.x(f), lane + 5); g.stroke();
      }
    }
    if (this.path) {  // the frames a root path covers: a green stripe under the keys
      const [a, b] = this.path;
      g.fillStyle = "#059669";
      g.fillRect(this.x(a), lane - 4, Math.max(this.x(b) - this.x(a), 2), 3);
    }
    if (this.loop) {
      const [a, b] = this.loop;
      g.fillStyle = "#16a34a";
      g.fillRect(this.x(a), lane + 1, Math.max(this.x(b) - this.x(a), 2), 4);
    }
    const drag = this.drag, hoverKey = this.hover && this.hover.key;
    for (const k of this.keys) {
      const moving = drag && drag.kind === "keys" && this.selected.has(k.at);
      const at = moving ? k.at + drag.delta : k.at;
      if (!visible(at)) continue;
      const x = this.x(at), y = lane / 2, big = k === hoverKey ? 9 : 7, sel = this.selected.has(k.at);
      g.beginPath();
      g.moveTo(x, y - big); g.lineTo(x + big * 6 / 7, y); g.lineTo(x, y + big); g.lineTo(x - big * 6 / 7, y);
      g.closePath();
      const fill = sel ? "#d94a00" : "#ff7a00";
      if (k.groups) {  // a partial key (some joint groups only): hollow
        g.fillStyle = "#fff";
        g.fill();
        g.strokeStyle = fill;
        g.lineWidth = 2;
        g.stroke();
      } else {
        g.fillStyle = fill;
        g.fill();
      }
      if (sel || k === hoverKey) {
        g.strokeStyle = sel ? "#1f2937" : "#8a4a00";
        g.lineWidth = sel ? 2 : 1;
        g.beginPath();
        g.arc(x, y, big + 3, 0, 2 * Math.PI);
        g.stroke();
      }
      g.lineWidth = 1;
      if (k.posed || (k.src !== null && k.src !== k.at)) {
        g.fillStyle = "#8a4a00";
        g.fillText(k.posed ? "✎" : `←${k.src}`, x + 8, y + 3);
      }
    }
    if (this.hover) {
      const x = this.x(this.hover.frame);
      g.strokeStyle = "rgba(0,0,0,0.25)";
      g.beginPath(); g.moveTo(x, 0); g.lineTo(x, h); g.stroke();
      const text = `frame ${this.hover.frame} · ${(this.hover.frame / this.fps).toFixed(2)} s`
        + (hoverKey ? " · key" : "");
      g.fillStyle = "#333";
      g.fillText(text, Math.min(x + 4, w - 120), 10);
    }
    const x = this.x(this.current);
    g.strokeStyle = "#2a6df4";
    g.lineWidth = 2;
    g.beginPath();
    g.moveTo(x, 0);
    g.lineTo(x, h);
    g.stroke();
    g.lineWidth = 1;
  }
}
