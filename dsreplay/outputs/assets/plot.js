/* dsreplay inline SVG plots: time series and x-y plots with zoom, pan and hover.
 *
 * No dependencies; the report inlines this file. Interaction:
 *   wheel: zoom around the cursor (time plots: the time axis; x-y plots: both axes)
 *   drag: zoom to the dragged box;  shift+drag: pan;  double-click: reset
 *   hover: values of every trace at the cursor (time plots) or the nearest point (x-y)
 * Time plots of one "group" share their time axis (zooming one zooms all).
 */
(function () {
  "use strict";
  var NS = "http://www.w3.org/2000/svg";
  var groups = {};
  var M = { l: 70, r: 14, t: 26, b: 34 };

  // Text from the data (series names, labels) only ever goes in as text nodes, never as HTML.
  function swatch(color) {
    var sp = document.createElement("span");
    sp.style.color = color;
    sp.textContent = "\u25a0";
    return sp;
  }

  function bold(text) {
    var b = document.createElement("b");
    b.textContent = text;
    return b;
  }

  function fill(node, rows) {
    node.textContent = "";
    rows.forEach(function (row, k) {
      if (k) node.appendChild(document.createElement("br"));
      row.forEach(function (part) {
        node.appendChild(typeof part === "string" ? document.createTextNode(part) : part);
      });
    });
  }

  function el(tag, attrs, parent) {
    var e = document.createElementNS(NS, tag);
    for (var k in attrs) if (attrs[k] !== undefined && attrs[k] !== null) e.setAttribute(k, attrs[k]);
    if (parent) parent.appendChild(e);
    return e;
  }

  function niceTicks(lo, hi, n) {
    if (!(hi > lo)) { hi = lo + 1; }
    var span = hi - lo, step = Math.pow(10, Math.floor(Math.log10(span / n)));
    var err = (n * step) / span;
    if (err <= 0.15) step *= 10; else if (err <= 0.35) step *= 5; else if (err <= 0.75) step *= 2;
    var out = [], v = Math.ceil(lo / step) * step;
    for (; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
    return { ticks: out, step: step };
  }

  function fmt(v, step) {
    if (v === null || v === undefined || !isFinite(v)) return "–";
    var a = Math.abs(v);
    if (a !== 0 && (a >= 1e5 || a < 1e-3)) return v.toExponential(2);
    var d = step ? Math.max(0, Math.min(6, -Math.floor(Math.log10(step)) + 1)) : 4;
    return v.toFixed(d);
  }

  function finiteRange(arrs, lo, hi, xs, nopad) {
    var mn = Infinity, mx = -Infinity;
    for (var i = 0; i < arrs.length; i++) {
      var y = arrs[i], x = xs ? xs[i] : null;
      if (!y) continue;
      var a = 0, b = y.length;
      if (x && lo !== undefined) { a = Math.max(0, lowerBound(x, lo) - 1); b = Math.min(y.length, lowerBound(x, hi) + 1); }
      for (var j = a; j < b; j++) {
        var v = y[j];
        if (v === null || !isFinite(v)) continue;
        if (v < mn) mn = v;
        if (v > mx) mx = v;
      }
    }
    if (mn === Infinity) return [0, 1];
    if (mn === mx) { var d = Math.abs(mn) * 0.1 || 1; return [mn - d, mx + d]; }
    var pad = nopad ? 0 : (mx - mn) * 0.06;
    return [mn - pad, mx + pad];
  }

  function lowerBound(x, v) {
    var lo = 0, hi = x.length;
    while (lo < hi) { var mid = (lo + hi) >> 1; if (x[mid] < v) lo = mid + 1; else hi = mid; }
    return lo;
  }

  function Plot(container, spec) {
    this.spec = spec;
    this.kind = spec.kind || "time";
    this.container = container;
    this.width = spec.width || container.clientWidth || 800;
    this.height = spec.height || (this.kind === "xy" ? this.width : 220);
    var wrap = document.createElement("div");
    wrap.className = "plotwrap";
    container.appendChild(wrap);
    this.svg = el("svg", { width: this.width, height: this.height, viewBox: "0 0 " + this.width + " " + this.height,
                           "class": "plot-svg" }, wrap);
    this.tip = document.createElement("div");
    this.tip.className = "plot-tip";
    wrap.appendChild(this.tip);
    this.pw = this.width - M.l - M.r;
    this.ph = this.height - M.t - M.b;
    var id = "clip" + Math.random().toString(36).slice(2);
    var defs = el("defs", {}, this.svg);
    el("rect", { x: 0, y: 0, width: this.pw, height: this.ph }, el("clipPath", { id: id }, defs));
    this.root = el("g", { transform: "translate(" + M.l + "," + M.t + ")" }, this.svg);
    this.axesG = el("g", { "class": "axes" }, this.root);
    this.dataG = el("g", { "clip-path": "url(#" + id + ")" }, this.root);
    this.overG = el("g", {}, this.root);
    el("text", { x: M.l, y: 16, "class": "plot-title" }, this.svg).textContent = spec.title || "";
    if (spec.ylabel) {
      var yl = el("text", { x: 12, y: M.t + this.ph / 2, "class": "plot-label",
                            transform: "rotate(-90 12 " + (M.t + this.ph / 2) + ")", "text-anchor": "middle" }, this.svg);
      yl.textContent = spec.ylabel;
    }
    if (spec.xlabel) {
      el("text", { x: M.l + this.pw / 2, y: this.height - 4, "class": "plot-label", "text-anchor": "middle" },
         this.svg).textContent = spec.xlabel;
    }
    this.legend(wrap);
    this.home = this.fullRange();
    this.view = this.home.slice();
    if (spec.group) { (groups[spec.group] = groups[spec.group] || []).push(this); }
    this.bind();
    this.render();
  }

  Plot.prototype.legend = function (wrap) {
    var lg = document.createElement("div");
    lg.className = "plot-legend";
    var self = this;
    (this.spec.series || []).forEach(function (s, i) {
      if (s.legend === false) return;
      var item = document.createElement("span");
      item.className = "lg-item";
      var sw = document.createElement("i");
      sw.style.background = s.color;
      item.appendChild(sw);
      item.appendChild(document.createTextNode(s.name));
      item.title = "click to show/hide";
      item.onclick = function () { s.hidden = !s.hidden; item.style.opacity = s.hidden ? 0.35 : 1; self.render(); };
      lg.appendChild(item);
    });
    wrap.appendChild(lg);
  };

  Plot.prototype.fullRange = function () {
    var sp = this.spec, ser = sp.series || [];
    var xs = ser.map(function (s) { return s.x; }), ys = ser.map(function (s) { return s.y; });
    (sp.points || []).forEach(function (p) { xs.push([p.x]); ys.push([p.y]); });
    (sp.arrows ? [sp.arrows] : []).forEach(function (a) { xs.push(a.x); ys.push(a.y); });
    var xr = sp.xrange || finiteRange(xs), yr = sp.yrange || finiteRange(ys.concat((sp.rects || []).map(function (r) { return [r.y0, r.y1]; })));
    if (!sp.xrange && this.kind === "time") xr = finiteRange(xs, undefined, undefined, null, true);
    if (this.kind === "xy" && sp.equal !== false) {
      // equal aspect: widen the narrower axis
      var cx = (xr[0] + xr[1]) / 2, cy = (yr[0] + yr[1]) / 2;
      var sx = (xr[1] - xr[0]) / this.pw, sy = (yr[1] - yr[0]) / this.ph, s = Math.max(sx, sy);
      xr = [cx - s * this.pw / 2, cx + s * this.pw / 2];
      yr = [cy - s * this.ph / 2, cy + s * this.ph / 2];
    }
    return [xr[0], xr[1], yr[0], yr[1]];
  };

  Plot.prototype.autoY = function () {
    if (this.kind !== "time" || this.spec.yrange) return;
    var ser = (this.spec.series || []).filter(function (s) { return !s.hidden; });
    var r = finiteRange(ser.map(function (s) { return s.y; }), this.view[0], this.view[1], ser.map(function (s) { return s.x; }));
    this.view[2] = r[0]; this.view[3] = r[1];
  };

  Plot.prototype.sx = function (x) { return (x - this.view[0]) / (this.view[1] - this.view[0]) * this.pw; };
  Plot.prototype.sy = function (y) { return this.ph - (y - this.view[2]) / (this.view[3] - this.view[2]) * this.ph; };
  Plot.prototype.ix = function (px) { return this.view[0] + px / this.pw * (this.view[1] - this.view[0]); };
  Plot.prototype.iy = function (py) { return this.view[2] + (this.ph - py) / this.ph * (this.view[3] - this.view[2]); };

  Plot.prototype.pathOf = function (x, y) {
    var d = [], pen = false, a = 0, b = x.length;
    if (this.kind === "time") { a = Math.max(0, lowerBound(x, this.view[0]) - 1); b = Math.min(x.length, lowerBound(x, this.view[1]) + 1); }
    for (var i = a; i < b; i++) {
      var xv = x[i], yv = y[i];
      if (xv === null || yv === null || !isFinite(xv) || !isFinite(yv)) { pen = false; continue; }
      d.push((pen ? "L" : "M") + this.sx(xv).toFixed(1) + " " + this.sy(yv).toFixed(1));
      pen = true;
    }
    return d.join("");
  };

  Plot.prototype.render = function () {
    var self = this, sp = this.spec;
    this.autoY();
    while (this.axesG.firstChild) this.axesG.removeChild(this.axesG.firstChild);
    while (this.dataG.firstChild) this.dataG.removeChild(this.dataG.firstChild);
    var ax = this.axesG;
    el("rect", { x: 0, y: 0, width: this.pw, height: this.ph, "class": "plot-bg" }, ax);
    var xt = niceTicks(this.view[0], this.view[1], Math.max(3, Math.floor(this.pw / 90)));
    var yt = niceTicks(this.view[2], this.view[3], Math.max(3, Math.floor(this.ph / 45)));
    xt.ticks.forEach(function (v) {
      var x = self.sx(v);
      el("line", { x1: x, x2: x, y1: 0, y2: self.ph, "class": "grid" }, ax);
      el("text", { x: x, y: self.ph + 14, "text-anchor": "middle", "class": "tick" }, ax).textContent = fmt(v, xt.step);
    });
    yt.ticks.forEach(function (v) {
      var y = self.sy(v);
      el("line", { x1: 0, x2: self.pw, y1: y, y2: y, "class": "grid" }, ax);
      el("text", { x: -5, y: y + 4, "text-anchor": "end", "class": "tick" }, ax).textContent = fmt(v, yt.step);
    });
    el("rect", { x: 0, y: 0, width: this.pw, height: this.ph, "class": "plot-frame" }, ax);
    var g = this.dataG;
    (sp.bands || []).forEach(function (b) {
      var x0 = self.sx(b.x0), x1 = self.sx(b.x1);
      el("rect", { x: Math.min(x0, x1), y: 0, width: Math.abs(x1 - x0), height: self.ph, fill: b.color || "#f2c94c",
                   "fill-opacity": b.opacity || 0.18, "class": "band" }, g);
    });
    (sp.rects || []).forEach(function (r) {
      var x0 = self.sx(r.x0), x1 = self.sx(r.x1), y0 = self.sy(r.y0), y1 = self.sy(r.y1);
      el("rect", { x: Math.min(x0, x1), y: Math.min(y0, y1), width: Math.max(1, Math.abs(x1 - x0)),
                   height: Math.max(1, Math.abs(y1 - y0)), fill: r.color, "fill-opacity": r.opacity || 0.25 }, g);
    });
    (sp.hlines || []).forEach(function (h) {
      var y = self.sy(h.y);
      el("line", { x1: 0, x2: self.pw, y1: y, y2: y, stroke: h.color || "#555", "stroke-dasharray": "5 4",
                   "stroke-width": 1 }, g);
    });
    if (sp.arrows) {
      var A = sp.arrows, d = [], sc = A.scale || 1;
      for (var i = 0; i < A.x.length; i++) {
        var x0 = this.sx(A.x[i]), y0 = this.sy(A.y[i]);
        var x1 = this.sx(A.x[i] + A.u[i] * sc), y1 = this.sy(A.y[i] + A.v[i] * sc);
        var dx = x1 - x0, dy = y1 - y0, L = Math.sqrt(dx * dx + dy * dy);
        if (!(L > 0.5)) continue;
        var ux = dx / L, uy = dy / L, h = Math.min(5, L * 0.4);
        d.push("M" + x0.toFixed(1) + " " + y0.toFixed(1) + "L" + x1.toFixed(1) + " " + y1.toFixed(1));
        d.push("M" + (x1 - h * (ux - 0.5 * uy)).toFixed(1) + " " + (y1 - h * (uy + 0.5 * ux)).toFixed(1) + "L" + x1.toFixed(1) + " " +
               y1.toFixed(1) + "L" + (x1 - h * (ux + 0.5 * uy)).toFixed(1) + " " + (y1 - h * (uy - 0.5 * ux)).toFixed(1));
      }
      el("path", { d: d.join(""), stroke: A.color || "#999", "stroke-width": 1, fill: "none", "class": "arrows" }, g);
    }
    (sp.series || []).forEach(function (s) {
      if (s.hidden) return;
      el("path", { d: self.pathOf(s.x, s.y), stroke: s.color, "stroke-width": s.width || 1.3, fill: "none",
                   "stroke-dasharray": s.dash || null, "stroke-opacity": s.opacity || 1, "class": "trace",
                   "stroke-linejoin": "round" }, g);
    });
    (sp.points || []).forEach(function (p) {
      var x = self.sx(p.x), y = self.sy(p.y);
      if (p.marker === "x") {
        el("path", { d: "M" + (x - 5) + " " + (y - 5) + "L" + (x + 5) + " " + (y + 5) + "M" + (x - 5) + " " + (y + 5) + "L" + (x + 5) + " " + (y - 5),
                     stroke: p.color, "stroke-width": 2, "class": "marker" }, g);
      } else {
        el("circle", { cx: x, cy: y, r: p.r || 5, fill: p.color, stroke: "#fff", "stroke-width": 1, "class": "marker" }, g);
      }
      if (p.label) el("text", { x: x + 7, y: y - 6, "class": "pt-label" }, g).textContent = p.label;
    });
  };

  Plot.prototype.setView = function (v, fromGroup) {
    this.view = v.slice();
    this.render();
    if (!fromGroup && this.spec.group && this.kind === "time") {
      var self = this;
      groups[this.spec.group].forEach(function (p) { if (p !== self) { p.view[0] = v[0]; p.view[1] = v[1]; p.render(); } });
    }
  };

  Plot.prototype.bind = function () {
    var self = this, svg = this.svg, drag = null, box = null;
    function local(ev) {
      var r = svg.getBoundingClientRect();
      return [(ev.clientX - r.left) * self.width / r.width - M.l, (ev.clientY - r.top) * self.height / r.height - M.t];
    }
    svg.addEventListener("wheel", function (ev) {
      ev.preventDefault();
      var p = local(ev), f = ev.deltaY > 0 ? 1.25 : 0.8, v = self.view.slice();
      var cx = self.ix(p[0]), cy = self.iy(p[1]);
      v[0] = cx - (cx - v[0]) * f; v[1] = cx + (v[1] - cx) * f;
      if (self.kind === "xy") { v[2] = cy - (cy - v[2]) * f; v[3] = cy + (v[3] - cy) * f; }
      self.setView(v);
    }, { passive: false });
    svg.addEventListener("mousedown", function (ev) {
      var p = local(ev);
      drag = { p: p, view: self.view.slice(), pan: ev.shiftKey };
      if (!drag.pan) box = el("rect", { x: p[0], y: self.kind === "time" ? 0 : p[1], width: 0,
                                         height: self.kind === "time" ? self.ph : 0, "class": "zoombox" }, self.overG);
      ev.preventDefault();
    });
    window.addEventListener("mousemove", function (ev) {
      if (!drag) return;
      var p = local(ev);
      if (drag.pan) {
        var dx = (p[0] - drag.p[0]) / self.pw * (drag.view[1] - drag.view[0]);
        var dy = (p[1] - drag.p[1]) / self.ph * (drag.view[3] - drag.view[2]);
        var v = drag.view.slice();
        v[0] -= dx; v[1] -= dx;
        if (self.kind === "xy") { v[2] += dy; v[3] += dy; }
        self.setView(v);
      } else if (box) {
        box.setAttribute("x", Math.min(p[0], drag.p[0])); box.setAttribute("width", Math.abs(p[0] - drag.p[0]));
        if (self.kind !== "time") { box.setAttribute("y", Math.min(p[1], drag.p[1])); box.setAttribute("height", Math.abs(p[1] - drag.p[1])); }
      }
    });
    window.addEventListener("mouseup", function (ev) {
      if (!drag) return;
      var p = local(ev), d = drag;
      drag = null;
      if (box) { box.parentNode.removeChild(box); box = null; }
      if (d.pan || Math.abs(p[0] - d.p[0]) < 4) return;
      var v = self.view.slice();
      v[0] = self.ix(Math.min(p[0], d.p[0])); v[1] = self.ix(Math.max(p[0], d.p[0]));
      if (self.kind === "xy") {
        if (Math.abs(p[1] - d.p[1]) < 4) return;
        var y0 = self.iy(Math.max(p[1], d.p[1])), y1 = self.iy(Math.min(p[1], d.p[1]));
        if (self.spec.equal === false) { v[2] = y0; v[3] = y1; } else {
          var cx = (v[0] + v[1]) / 2, cy = (y0 + y1) / 2, s = Math.max((v[1] - v[0]) / self.pw, (y1 - y0) / self.ph);
          v = [cx - s * self.pw / 2, cx + s * self.pw / 2, cy - s * self.ph / 2, cy + s * self.ph / 2];
        }
      }
      self.setView(v);
    });
    svg.addEventListener("dblclick", function () { self.setView(self.home); });
    svg.addEventListener("mousemove", function (ev) { if (!drag) self.hover(local(ev)); });
    svg.addEventListener("mouseleave", function () { self.tip.style.display = "none"; self.clearHover(); });
  };

  Plot.prototype.clearHover = function () {
    if (this.cross) { this.cross.parentNode.removeChild(this.cross); this.cross = null; }
  };

  Plot.prototype.hover = function (p) {
    var self = this;
    this.clearHover();
    if (p[0] < 0 || p[0] > this.pw || p[1] < 0 || p[1] > this.ph) { this.tip.style.display = "none"; return; }
    var rows = [], g = el("g", {}, this.overG);
    this.cross = g;
    if (this.kind === "time") {
      var t = this.ix(p[0]);
      el("line", { x1: p[0], x2: p[0], y1: 0, y2: this.ph, "class": "cross" }, g);
      rows.push([bold((this.spec.xlabel || "t") + " = " + fmt(t))]);
      (this.spec.series || []).forEach(function (s) {
        if (s.hidden || !s.x.length || s.tooltip === false) return;
        var i = lowerBound(s.x, t);
        if (i > 0 && (i >= s.x.length || Math.abs(s.x[i - 1] - t) < Math.abs(s.x[i] - t))) i--;
        if (i >= s.x.length) return;
        var y = s.y[i];
        if (y === null || !isFinite(y)) return;
        el("circle", { cx: self.sx(s.x[i]), cy: self.sy(y), r: 3, fill: s.color }, g);
        rows.push([swatch(s.color), " " + s.name + ": " + fmt(y)]);
      });
    } else {
      var best = null, bd = 144;
      (this.spec.series || []).forEach(function (s) {
        if (s.hidden) return;
        for (var i = 0; i < s.x.length; i++) {
          if (s.x[i] === null) continue;
          var dx = self.sx(s.x[i]) - p[0], dy = self.sy(s.y[i]) - p[1], d = dx * dx + dy * dy;
          if (d < bd) { bd = d; best = [s.name, s.x[i], s.y[i], s.color, s.t ? s.t[i] : null]; }
        }
      });
      (this.spec.points || []).forEach(function (q) {
        var dx = self.sx(q.x) - p[0], dy = self.sy(q.y) - p[1], d = dx * dx + dy * dy;
        if (d < bd) { bd = d; best = [q.tip || q.label || "point", q.x, q.y, q.color, null]; }
      });
      var xl = this.spec.xlabel || "x", yl = this.spec.ylabel || "y";
      rows.push([xl + " = " + fmt(this.ix(p[0])) + ", " + yl + " = " + fmt(this.iy(p[1]))]);
      if (best) {
        el("circle", { cx: this.sx(best[1]), cy: this.sy(best[2]), r: 4, fill: "none", stroke: best[3], "stroke-width": 2 }, g);
        rows.push([swatch(best[3]), " " + best[0] + ": (" + fmt(best[1]) + ", " + fmt(best[2]) + ")" +
                  (best[4] !== null ? " at t = " + fmt(best[4]) + " s" : "")]);
      }
    }
    fill(this.tip, rows);
    this.tip.style.display = "block";
    var left = p[0] + M.l + 14;
    if (left > this.width - 220) left = p[0] + M.l - 230;
    this.tip.style.left = left + "px";
    this.tip.style.top = Math.max(0, p[1] + M.t - 10) + "px";
  };

  window.DSPlot = {
    create: function (container, spec) { return new Plot(container, spec); },
    groups: groups
  };
})();
