// truscal label: the page. Served by `truscal label` itself; talks only to that server.
//
// Coordinates: image pixels (u, v) = (column, row) with pixel centres at integers, as in
// labels.csv; the image is drawn with its top-left corner (u, v) = (-0.5, -0.5) at canvas
// point (ox, oy) and `scale` canvas CSS pixels per image pixel.
//
// A label is the needle's AXIS point. The echo the eye sees is the wall nearest the
// transducer, half a diameter (`axis_offset_px`) back along the beam: +v in S, radially from
// the fan apex in T (the detector's own geometry, from /api/state). Marks show both: a dot at
// the echo, a cross at the axis point, a ring of the needle's radius around it.
"use strict";
(function () {
  const canvas = document.getElementById("view");
  const ctx = canvas.getContext("2d");
  const $ = (id) => document.getElementById(id);

  const st = {
    frames: [],
    order: [],
    geometry: {},
    files: [],
    history: 0,
    cur: 0,
    view: null, // {scale, ox, oy, w, h}
    mode: "file", // how accept / no needle / skip move on: "file" order or "look" order
    clickMarks: "axis", // a click marks the "axis" point, or the "echo" (the axis falls behind it)
    visited: new Set(),
    images: new Map(),
    hover: null,
    drag: null,
    pending: 0,
    queue: Promise.resolve(),
    status: "",
    statusClass: "",
    ready: false,
  };

  const COLORS = { label: "#5f5", proposal: "#fb3", hover: "#3cf" };

  function frame() {
    return st.frames[st.cur];
  }

  // Unit vector along the beam (away from the transducer) at (u, v).
  function beamDir(plane, u, v) {
    const apex = st.geometry[plane] && st.geometry[plane].apex_px;
    if (plane === "T" && apex) {
      const du = u - apex[0], dv = v - apex[1];
      const n = Math.hypot(du, dv);
      if (n > 1e-9) return [du / n, dv / n];
    }
    return [0, 1];
  }

  function offset(plane) {
    return (st.geometry[plane] && st.geometry[plane].axis_offset_px) || 0;
  }

  // The echo of the axis point (u, v): half a diameter back toward the transducer.
  function echoOf(plane, u, v) {
    const d = beamDir(plane, u, v), o = offset(plane);
    return [u - o * d[0], v - o * d[1]];
  }

  // The axis point behind an echo at (u, v).
  function axisOfEcho(plane, u, v) {
    const d = beamDir(plane, u, v), o = offset(plane);
    return [u + o * d[0], v + o * d[1]];
  }

  function toCanvas(u, v) {
    const w = st.view;
    return [w.ox + (u + 0.5) * w.scale, w.oy + (v + 0.5) * w.scale];
  }

  function toImage(x, y) {
    const w = st.view;
    return [(x - w.ox) / w.scale - 0.5, (y - w.oy) / w.scale - 0.5];
  }

  function local(e) {
    const r = canvas.getBoundingClientRect();
    return [e.clientX - r.left, e.clientY - r.top];
  }

  function round2(x) {
    return Math.round(x * 100) / 100;
  }

  function fmt(x) {
    return x.toFixed(2);
  }

  function setStatus(text, cls) {
    st.status = text;
    st.statusClass = cls || "";
    const s = $("status");
    s.textContent = text;
    s.className = st.statusClass;
  }

  function image(id) {
    let img = st.images.get(id);
    if (!img) {
      img = new Image();
      img.onload = () => {
        if (id === st.cur) {
          if (!st.view || st.view.w !== img.naturalWidth || st.view.h !== img.naturalHeight) fit();
          draw();
        }
      };
      img.onerror = () => {
        if (id === st.cur) setStatus("cannot load " + st.frames[id].rel, "error");
      };
      img.src = st.frames[id].url;
      st.images.set(id, img);
    }
    return img;
  }

  function loaded(img) {
    return img && img.complete && img.naturalWidth > 0;
  }

  function resizeCanvas() {
    const dpr = window.devicePixelRatio || 1;
    canvas.width = Math.round(canvas.clientWidth * dpr);
    canvas.height = Math.round(canvas.clientHeight * dpr);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  }

  // The whole image in view.
  function fit() {
    const img = image(st.cur);
    if (!loaded(img)) return;
    const w = img.naturalWidth, h = img.naturalHeight;
    const cw = canvas.clientWidth, ch = canvas.clientHeight;
    const scale = Math.min(cw / w, ch / h) * 0.98;
    st.view = { scale, ox: (cw - w * scale) / 2, oy: (ch - h * scale) / 2, w, h };
  }

  function oneToOne() {
    if (!st.view) return;
    zoomAt([canvas.clientWidth / 2, canvas.clientHeight / 2], 1 / st.view.scale);
  }

  // Zoom by `factor` keeping the image point under canvas point p in place.
  function zoomAt(p, factor) {
    const w = st.view;
    if (!w) return;
    const scale = Math.min(64, Math.max(0.05, w.scale * factor));
    const f = scale / w.scale;
    w.ox = p[0] - (p[0] - w.ox) * f;
    w.oy = p[1] - (p[1] - w.oy) * f;
    w.scale = scale;
    draw();
  }

  function mark(plane, u, v, color, dashed, text) {
    const o = offset(plane);
    const [cx, cy] = toCanvas(u, v);
    const e = echoOf(plane, u, v);
    const [ex, ey] = toCanvas(e[0], e[1]);
    ctx.save();
    ctx.strokeStyle = color;
    ctx.fillStyle = color;
    ctx.lineWidth = 1.5;
    if (dashed) ctx.setLineDash([4, 3]);
    const r = o * st.view.scale;
    if (r > 3) {
      ctx.beginPath();
      ctx.arc(cx, cy, r, 0, 2 * Math.PI);
      ctx.stroke();
    }
    ctx.setLineDash([]);
    ctx.beginPath();
    ctx.moveTo(cx - 7, cy);
    ctx.lineTo(cx + 7, cy);
    ctx.moveTo(cx, cy - 7);
    ctx.lineTo(cx, cy + 7);
    if (o > 0) {
      ctx.moveTo(ex, ey);
      ctx.lineTo(cx, cy);
    }
    ctx.stroke();
    if (o > 0) {
      ctx.beginPath();
      ctx.arc(ex, ey, 2.5, 0, 2 * Math.PI);
      ctx.fill();
    }
    if (text) {
      ctx.font = "12px system-ui, sans-serif";
      // proposal above right, label below right: both readable where they coincide
      ctx.fillText(text, cx + 9, color === COLORS.proposal ? cy - 9 : cy + 19);
    }
    ctx.restore();
  }

  function banner(text, color) {
    ctx.save();
    ctx.font = "bold 20px system-ui, sans-serif";
    ctx.fillStyle = color;
    ctx.fillText(text, 16, 32);
    ctx.restore();
  }

  // The axis point a click at canvas point p places.
  function clickPoint(p) {
    const f = frame();
    let [u, v] = toImage(p[0], p[1]);
    if (st.clickMarks === "echo") [u, v] = axisOfEcho(f.plane, u, v);
    return [round2(u), round2(v)];
  }

  function describe(label) {
    if (!label) return "none yet";
    if (label.kind === "none") return "no needle";
    return "(" + fmt(label.u) + ", " + fmt(label.v) + ")";
  }

  function header() {
    const f = frame();
    const n = st.frames.length;
    const done = st.frames.filter((x) => x.label).length;
    $("where").textContent =
      "frame " + (st.cur + 1) + "/" + n + " · " + f.plane + " · " + f.rel + " · " + done + " labelled";
    let p = "proposal: ";
    if (!f.proposal) p += "none (the detector could not read the frame)";
    else if (!f.proposal.uv) p += "no needle (score " + fmt(f.proposal.score) + ")";
    else p += "(" + fmt(f.proposal.uv[0]) + ", " + fmt(f.proposal.uv[1]) + ") score " + fmt(f.proposal.score);
    let h = "";
    if (st.hover && st.view && !f.refused) {
      const [u, v] = clickPoint(st.hover);
      h = " · cursor: axis (" + fmt(u) + ", " + fmt(v) + ")";
    }
    $("what").textContent =
      p + " · label: " + describe(f.label) + " · walk: " + (st.mode === "look" ? "worth a look" : "file order") +
      " · clicks mark the " + st.clickMarks + h;
  }

  function draw() {
    if (!st.frames.length) return;
    const f = frame();
    ctx.clearRect(0, 0, canvas.clientWidth, canvas.clientHeight);
    header();
    if (f.refused) {
      banner("cannot show this frame: " + f.refused, "#f66");
      return;
    }
    const img = image(st.cur);
    if (!loaded(img) || !st.view) {
      st.ready = false;
      return;
    }
    const w = st.view;
    ctx.imageSmoothingEnabled = w.scale < 2;
    ctx.drawImage(img, w.ox, w.oy, w.w * w.scale, w.h * w.scale);
    if (f.proposal && f.proposal.uv) {
      mark(f.plane, f.proposal.uv[0], f.proposal.uv[1], COLORS.proposal, true, "proposal " + fmt(f.proposal.score));
    }
    if (f.label && f.label.kind === "point") mark(f.plane, f.label.u, f.label.v, COLORS.label, false, "label");
    if (f.label && f.label.kind === "none") banner("no needle", COLORS.label);
    if (st.hover && !st.drag) {
      const [u, v] = clickPoint(st.hover);
      mark(f.plane, u, v, COLORS.hover, false, "");
    }
    st.ready = true;
  }

  function show(id) {
    if (id < 0 || id >= st.frames.length) return;
    st.cur = id;
    st.visited.add(id);
    st.ready = false;
    history.replaceState(null, "", "#" + encodeURIComponent(st.frames[id].rel));
    const img = image(id);
    if (loaded(img) && (!st.view || st.view.w !== img.naturalWidth || st.view.h !== img.naturalHeight)) fit();
    // the next frames in both walks, ahead of time
    for (const j of [id + 1, id + 2, nextWorthId()]) {
      if (j !== undefined && j < st.frames.length && !st.frames[j].refused) image(j);
    }
    draw();
  }

  // Sends a change; answers are applied in order. `after` runs with the server's answer.
  function send(path, body, after) {
    st.pending++;
    st.queue = st.queue
      .then(() =>
        fetch(path, {
          method: "POST",
          headers: { "Content-Type": "application/json" },
          body: JSON.stringify(body),
        })
      )
      .then(async (r) => {
        const text = await r.text();
        if (!r.ok) throw new Error(text.trim() || "HTTP " + r.status);
        return JSON.parse(text);
      })
      .then((ans) => {
        if (ans.frame !== null && ans.frame !== undefined) {
          st.frames[ans.frame].label = ans.label;
          setStatus("saved " + ans.file, "ok");
        }
        st.order = ans.order;
        st.history = ans.history;
        if (after) after(ans);
      })
      .catch((err) => {
        setStatus("not saved: " + err.message, "error");
        return refresh();
      })
      .finally(() => {
        st.pending--;
        draw();
      });
  }

  function change(body, predicted) {
    const f = frame();
    if (f.refused) return false;
    f.label = predicted;
    send("/api/label", Object.assign({ frame: st.cur }, body));
    return true;
  }

  function accept() {
    const f = frame();
    if (!f.proposal) {
      setStatus("no proposal here (the detector could not read the frame)", "error");
      return;
    }
    const uv = f.proposal.uv;
    const predicted = uv ? { kind: "point", u: uv[0], v: uv[1] } : { kind: "none" };
    if (change({ kind: "proposal" }, predicted)) advance();
  }

  function noNeedle() {
    if (change({ kind: "no-needle" }, { kind: "none" })) advance();
  }

  function place(p) {
    const f = frame();
    if (f.refused || !st.view) return;
    const [u, v] = clickPoint(p);
    change({ kind: "point", u, v }, { kind: "point", u, v });
    draw();
  }

  function undo() {
    send("/api/undo", {}, (ans) => {
      if (ans.frame === null || ans.frame === undefined) setStatus("nothing to undo", "");
      else show(ans.frame);
    });
  }

  function nextWorthId() {
    return st.order.find((i) => i !== st.cur && !st.visited.has(i) && !st.frames[i].refused);
  }

  function nextWorth() {
    st.mode = "look";
    const id = nextWorthId();
    if (id === undefined) setStatus("every frame has been looked at", "");
    else show(id);
  }

  function advance() {
    if (st.mode === "look") return nextWorth();
    if (st.cur + 1 < st.frames.length) show(st.cur + 1);
    else setStatus("that was the last frame", "");
  }

  function back() {
    st.mode = "file";
    show(st.cur - 1);
  }

  function refresh() {
    return fetch("/api/state")
      .then((r) => r.json())
      .then((s) => {
        st.frames = s.frames;
        st.order = s.order;
        st.geometry = s.geometry;
        st.files = s.files;
        st.history = s.history;
        draw();
      });
  }

  document.addEventListener("keydown", (e) => {
    if (e.altKey || e.metaKey || !st.frames.length) return;
    if (e.ctrlKey) {
      if (e.key === "z") {
        undo();
        e.preventDefault();
      }
      return;
    }
    switch (e.key) {
      case "a":
      case "Enter":
        accept();
        break;
      case "x":
        noNeedle();
        break;
      case "s":
      case " ":
      case "ArrowRight":
        if (e.key === "ArrowRight") st.mode = "file";
        advance();
        break;
      case "ArrowLeft":
        back();
        break;
      case "z":
        undo();
        break;
      case "n":
        nextWorth();
        break;
      case "Delete":
        change({ kind: "clear" }, null);
        draw();
        break;
      case "e":
        st.clickMarks = st.clickMarks === "axis" ? "echo" : "axis";
        draw();
        break;
      case "0":
      case "f":
        fit();
        draw();
        break;
      case "1":
        oneToOne();
        break;
      case "+":
      case "=":
        zoomAt([canvas.clientWidth / 2, canvas.clientHeight / 2], 1.25);
        break;
      case "-":
        zoomAt([canvas.clientWidth / 2, canvas.clientHeight / 2], 0.8);
        break;
      default:
        return;
    }
    e.preventDefault();
  });

  canvas.addEventListener("mousedown", (e) => {
    if (!st.view) return;
    st.drag = { x: e.clientX, y: e.clientY, ox: st.view.ox, oy: st.view.oy, moved: false, button: e.button };
    canvas.focus();
    e.preventDefault();
  });
  window.addEventListener("mousemove", (e) => {
    if (e.target === canvas) st.hover = local(e);
    const d = st.drag;
    if (d) {
      const dx = e.clientX - d.x, dy = e.clientY - d.y;
      if (!d.moved && Math.hypot(dx, dy) > 4) {
        d.moved = true;
        canvas.classList.add("panning");
      }
      if (d.moved) {
        st.view.ox = d.ox + dx;
        st.view.oy = d.oy + dy;
      }
    }
    draw();
  });
  window.addEventListener("mouseup", (e) => {
    const d = st.drag;
    if (!d) return;
    st.drag = null;
    canvas.classList.remove("panning");
    if (!d.moved && d.button === 0) place(local(e));
    draw();
  });
  canvas.addEventListener("mouseleave", () => {
    st.hover = null;
    draw();
  });
  canvas.addEventListener(
    "wheel",
    (e) => {
      e.preventDefault();
      zoomAt(local(e), Math.exp(-e.deltaY * 0.0015));
    },
    { passive: false }
  );
  window.addEventListener("resize", () => {
    resizeCanvas();
    draw();
  });

  // For scripted use (the end-to-end test) and the curious: read-only views and the mapping.
  window.truscal = {
    get ready() {
      return st.ready && st.pending === 0;
    },
    frame: () => st.cur,
    pending: () => st.pending,
    toScreen: (u, v) => {
      const r = canvas.getBoundingClientRect();
      const [x, y] = toCanvas(u, v);
      return [r.left + x, r.top + y];
    },
    labels: () => st.frames.map((f) => f.label),
    proposals: () => st.frames.map((f) => f.proposal),
    view: () => Object.assign({}, st.view),
    status: () => st.status,
  };

  resizeCanvas();
  refresh()
    .then(() => {
      const want = decodeURIComponent(location.hash.slice(1));
      const at = st.frames.findIndex((f) => f.rel === want);
      show(at >= 0 ? at : 0);
      canvas.focus();
    })
    .catch((err) => setStatus("cannot reach truscal label: " + err.message, "error"));
})();
