// vhr view: live image-based relighting of an OLAT set in WebGL2 (seed 5.2.1).
//
// The OLAT stack is one RGB16F texture array (layer i = OLAT_i / (p_i * scale)); the
// fragment shader sums weight_i * texel_i over the layers (the weights are a C x 1 RGBA32F
// texture) and shows exposure * sum sRGB-encoded. The weights are the HDRI's voronoi
// projection (vhr.render.envmap.env_weights), computed here from the per-pixel condition map
// and radiance x solid angle the server sends (vhr.render.viewer.data.viewer_weights is
// the same computation in numpy). window.vhrViewer is the page's API (tests use it).
"use strict";

(function () {
  const $ = (id) => document.getElementById(id);
  const V = {
    meta: null, gl: null, camera: 0, scale: 1, hdri: null, rotate: 0, stops: 0,
    autoExposure: 1, weights: null, muted: new Set(), solo: -1, selected: -1,
    reference: -1, refTex: null, lastError: null, busy: 0,
  };
  window.vhrViewer = V;

  function status(msg, isError) {
    const s = $("status");
    s.textContent = msg;
    s.className = isError ? "error" : "";
    if (isError) V.lastError = msg;
  }

  async function fetchOk(url, opts) {
    const r = await fetch(url, opts);
    if (!r.ok) {
      let msg = r.status + " " + r.statusText;
      try { msg = (await r.json()).error || msg; } catch (e) { /* not JSON */ }
      throw new Error(msg);
    }
    return r;
  }

  // ---- WebGL -------------------------------------------------------------------------
  const VS = `#version 300 es
  void main() {
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
  }`;
  const SRGB = `
  vec3 srgb(vec3 c) {
    c = clamp(c, 0.0, 1.0);
    return mix(12.92 * c, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, c));
  }`;
  // The weights are a uniform array where the conditions fit the fragment uniforms (a
  // constant loop bound; fewer fetches per pixel), else a C x 1 RGBA32F texture.
  const fsRelight = (nCond, uniformWeights) => `#version 300 es
  precision highp float; precision highp int; precision highp sampler2DArray;
  #define NC ${nCond}
  uniform sampler2DArray olat;
  ${uniformWeights ? "uniform vec4 w[NC];" : "uniform highp sampler2D weights;"}
  uniform int height; uniform int xoff; uniform float exposure;
  out vec4 color;` + SRGB + `
  void main() {
    ivec2 p = ivec2(int(gl_FragCoord.x) - xoff, height - 1 - int(gl_FragCoord.y));
    vec3 s = vec3(0.0);
    for (int i = 0; i < NC; ++i) {
      ${uniformWeights ? "s += w[i].rgb * texelFetch(olat, ivec3(p, i), 0).rgb;"
                       : "s += texelFetch(weights, ivec2(i, 0), 0).rgb * texelFetch(olat, ivec3(p, i), 0).rgb;"}
    }
    color = vec4(srgb(s * exposure), 1.0);
  }`;
  const FS_IMAGE = `#version 300 es
  precision highp float; precision highp int;
  uniform highp sampler2D img;
  uniform int height; uniform int xoff; uniform float exposure;
  out vec4 color;` + SRGB + `
  void main() {
    ivec2 p = ivec2(int(gl_FragCoord.x) - xoff, height - 1 - int(gl_FragCoord.y));
    color = vec4(srgb(texelFetch(img, p, 0).rgb * exposure), 1.0);
  }`;

  function program(gl, fs) {
    const mk = (type, src) => {
      const s = gl.createShader(type);
      gl.shaderSource(s, src);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error("shader: " + gl.getShaderInfoLog(s));
      return s;
    };
    const p = gl.createProgram();
    gl.attachShader(p, mk(gl.VERTEX_SHADER, VS));
    gl.attachShader(p, mk(gl.FRAGMENT_SHADER, fs));
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error("program: " + gl.getProgramInfoLog(p));
    const u = {};
    const n = gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS);
    for (let i = 0; i < n; i++) {
      const name = gl.getActiveUniform(p, i).name;
      u[name] = gl.getUniformLocation(p, name);
    }
    return { p, u };
  }

  function nearest(gl, target) {
    gl.texParameteri(target, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
    gl.texParameteri(target, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
    gl.texParameteri(target, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(target, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
  }

  function initGL() {
    const canvas = $("view");
    const gl = canvas.getContext("webgl2", { antialias: false, depth: false, alpha: false,
                                             preserveDrawingBuffer: true });
    if (!gl) throw new Error("this browser gives no WebGL2 context");
    const m = V.meta;
    const maxLayers = gl.getParameter(gl.MAX_ARRAY_TEXTURE_LAYERS);
    const maxSize = gl.getParameter(gl.MAX_TEXTURE_SIZE);
    if (m.n_conditions > maxLayers) throw new Error(`${m.n_conditions} conditions exceed this browser's ${maxLayers} texture layers`);
    if (Math.max(m.width, m.height, m.n_conditions) > maxSize) throw new Error(`images of ${m.width}x${m.height} exceed this browser's ${maxSize}-texel textures (use --max-size)`);
    V.gl = gl;
    V.uniformWeights = m.n_conditions + 16 <= gl.getParameter(gl.MAX_FRAGMENT_UNIFORM_VECTORS) &&
      new URLSearchParams(location.search).get("weights") !== "texture";
    V.progRelight = program(gl, fsRelight(m.n_conditions, V.uniformWeights));
    V.progImage = program(gl, FS_IMAGE);
    V.olatTex = gl.createTexture();
    V.weightTex = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, V.weightTex);
    nearest(gl, gl.TEXTURE_2D);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    gl.pixelStorei(gl.PACK_ALIGNMENT, 1);
    V.vao = gl.createVertexArray();
  }

  function resizeCanvas() {
    const m = V.meta, c = $("view");
    const panels = V.reference >= 0 ? 2 : 1;
    c.width = m.width * panels;
    c.height = m.height;
    const zoom = Math.max(1, Math.floor(448 / Math.max(m.width, m.height)));
    c.style.width = (c.width * zoom) + "px";
    c.style.height = (c.height * zoom) + "px";
  }

  // ---- data --------------------------------------------------------------------------
  async function loadCamera(k) {
    const r = await fetchOk(`api/olat/${k}`);
    V.scale = parseFloat(r.headers.get("X-Vhr-Scale"));
    const data = new Uint16Array(await r.arrayBuffer());
    const m = V.meta, gl = V.gl;
    if (data.length !== m.n_conditions * m.width * m.height * 3) throw new Error("OLAT texture of unexpected size");
    gl.bindTexture(gl.TEXTURE_2D_ARRAY, V.olatTex);
    nearest(gl, gl.TEXTURE_2D_ARRAY);
    gl.texImage3D(gl.TEXTURE_2D_ARRAY, 0, gl.RGB16F, m.width, m.height, m.n_conditions, 0,
                  gl.RGB, gl.HALF_FLOAT, data);
    V.camera = k;
    $("camera").value = String(k);
  }

  async function loadHdri(id) {
    const info = await (await fetchOk(`api/hdri/${encodeURIComponent(id)}`)).json();
    const cond = new Uint16Array(await (await fetchOk(`api/hdri/${encodeURIComponent(id)}/cond`)).arrayBuffer());
    const contrib = new Float32Array(await (await fetchOk(`api/hdri/${encodeURIComponent(id)}/contrib`)).arrayBuffer());
    V.hdri = { id, info, cond, contrib, W: info.width, H: info.height };
    V.autoExposure = info.exposure;
    $("hdri").value = id;
    $("thumb").src = `api/hdri/${encodeURIComponent(id)}/thumb.png`;
  }

  // The HDRI's weights for the current rotation: pixel (i, j) adds its radiance x solid
  // angle to condition cond[i, (j - s) mod W], s = rotation in columns (blended between
  // the two whole-column shifts around it).
  function computeWeights() {
    const h = V.hdri, C = V.meta.n_conditions, W = h.W, H = h.H;
    const out = new Float64Array(C * 3);
    let s = (V.rotate / 360) * W;
    s = ((s % W) + W) % W;
    const k = Math.floor(s), f = s - k;
    for (const [shift, a] of [[k, 1 - f], [k + 1, f]]) {
      if (a === 0) continue;
      for (let i = 0; i < H; i++) {
        const row = i * W;
        for (let j = 0; j < W; j++) {
          let jj = j - shift;
          if (jj < 0) jj += W;
          const c = 3 * h.cond[row + jj], p = 3 * (row + j);
          out[c] += a * h.contrib[p];
          out[c + 1] += a * h.contrib[p + 1];
          out[c + 2] += a * h.contrib[p + 2];
        }
      }
    }
    V.weights = out;
  }

  // What the shader multiplies each layer with: the HDRI weight times the texture scale,
  // zero for muted conditions and, when one is soloed, for all others.
  function effectiveWeights() {
    const C = V.meta.n_conditions, eff = new Float32Array(C * 4);
    for (let c = 0; c < C; c++) {
      const on = V.solo >= 0 ? c === V.solo : !V.muted.has(c);
      for (let k = 0; k < 3; k++) eff[4 * c + k] = on ? V.weights[3 * c + k] * V.scale : 0;
    }
    return eff;
  }

  V.exposure = () => V.autoExposure * Math.pow(2, V.stops);

  function draw() {
    const gl = V.gl, m = V.meta;
    const eff = effectiveWeights();
    gl.bindVertexArray(V.vao);
    let P = V.progRelight;
    gl.useProgram(P.p);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D_ARRAY, V.olatTex);
    gl.uniform1i(P.u.olat, 0);
    if (V.uniformWeights) {
      gl.uniform4fv(P.u["w[0]"], eff);
    } else {
      gl.activeTexture(gl.TEXTURE1);
      gl.bindTexture(gl.TEXTURE_2D, V.weightTex);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, m.n_conditions, 1, 0, gl.RGBA, gl.FLOAT, eff);
      gl.uniform1i(P.u.weights, 1);
    }
    gl.uniform1i(P.u.height, m.height);
    gl.uniform1i(P.u.xoff, 0);
    gl.uniform1f(P.u.exposure, V.exposure());
    gl.viewport(0, 0, m.width, m.height);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
    if (V.reference >= 0 && V.refTex) {
      P = V.progImage;
      gl.useProgram(P.p);
      gl.activeTexture(gl.TEXTURE0);
      gl.bindTexture(gl.TEXTURE_2D, V.refTex);
      gl.uniform1i(P.u.img, 0);
      gl.uniform1i(P.u.height, m.height);
      gl.uniform1i(P.u.xoff, m.width);
      gl.uniform1f(P.u.exposure, V.exposure());
      gl.viewport(m.width, 0, m.width, m.height);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
    }
  }

  function render() {
    draw();
    drawSphere();
    $("rotate").value = String(V.rotate);
    $("rotate-out").textContent = V.rotate.toFixed(1);
    $("exposure").value = String(V.stops);
    $("exposure-out").textContent = V.stops.toFixed(1);
    $("solo").className = V.solo >= 0 ? "on" : "";
    $("mute").className = V.selected >= 0 && V.muted.has(V.selected) ? "on" : "";
    const m = V.meta;
    status(`${m.n_conditions} conditions, ${m.width}x${m.height}, camera ${m.cameras[V.camera]}, ` +
           `${V.hdri.info.name} rotated ${V.rotate.toFixed(1)} deg, exposure x${V.exposure().toPrecision(3)}` +
           (V.solo >= 0 ? `, solo ${V.solo}` : "") + (V.muted.size ? `, ${V.muted.size} muted` : ""));
  }

  let pending = false;
  function schedule() {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => { pending = false; try { render(); } catch (e) { status(String(e), true); } });
  }

  // ---- the light stage's conditions as a small sphere ---------------------------------
  const R = 70, CX = [80, 220], CY = 80;
  function spherePos(d) {  // front disc: seen from +Z (right = +X); back: seen from -Z
    return d[2] >= 0 ? [CX[0] + R * d[0], CY - R * d[1]] : [CX[1] - R * d[0], CY - R * d[1]];
  }

  function drawSphere() {
    const cv = $("sphere"), g = cv.getContext("2d"), m = V.meta, C = m.n_conditions;
    g.fillStyle = "#111";
    g.fillRect(0, 0, cv.width, cv.height);
    g.strokeStyle = "#555";
    for (const cx of CX) { g.beginPath(); g.arc(cx, CY, R, 0, 2 * Math.PI); g.stroke(); }
    g.fillStyle = "#aaa";
    g.font = "11px sans-serif";
    g.fillText("front (+Z)", CX[0] - 25, CY + R + 14);
    g.fillText("back (-Z)", CX[1] - 25, CY + R + 14);
    const w = V.weights;
    let hi = 0;
    for (let c = 0; c < C; c++) hi = Math.max(hi, w[3 * c], w[3 * c + 1], w[3 * c + 2]);
    hi = hi > 0 ? hi : 1;
    for (let c = 0; c < C; c++) {
      const [x, y] = spherePos(m.directions[c]);
      const r = Math.max(1.5, 0.9 * R * Math.sqrt(m.solid_angles[c] / Math.PI) / 2);
      const on = V.solo >= 0 ? c === V.solo : !V.muted.has(c);
      const col = [0, 1, 2].map((k) => Math.round(255 * Math.pow(Math.min(1, w[3 * c + k] / hi), 1 / 2.2)));
      g.fillStyle = on ? `rgb(${col[0]},${col[1]},${col[2]})` : "#333";
      g.beginPath(); g.arc(x, y, r, 0, 2 * Math.PI); g.fill();
      if (c === V.selected) { g.strokeStyle = "#ff0"; g.lineWidth = 2; g.beginPath(); g.arc(x, y, r + 2, 0, 2 * Math.PI); g.stroke(); g.lineWidth = 1; }
    }
    if (V.selected >= 0) {
      const c = V.selected, d = m.directions[c];
      $("cond-info").textContent = `condition ${c}: direction (${d.map((v) => v.toFixed(2)).join(", ")}), ` +
        `weight (${[0, 1, 2].map((k) => w[3 * c + k].toPrecision(3)).join(", ")})`;
    }
  }

  function pickCondition(ev) {
    const cv = $("sphere"), rect = cv.getBoundingClientRect();
    const x = (ev.clientX - rect.left) * cv.width / rect.width, y = (ev.clientY - rect.top) * cv.height / rect.height;
    let best = -1, bd = 1e9;
    V.meta.directions.forEach((d, c) => {
      const [px, py] = spherePos(d);
      const dd = (px - x) ** 2 + (py - y) ** 2;
      if (dd < bd) { bd = dd; best = c; }
    });
    if (bd < 400) { V.selected = best; schedule(); }
  }

  // ---- the API (also used by the UI) --------------------------------------------------
  // set({camera, hdri, rotate, stops, solo, muted, reference}): apply, recompute, render.
  V.set = async function (o) {
    V.busy++;
    try {
      if (o.reference !== undefined && o.reference !== V.reference) {
        V.reference = o.reference;
        if (V.reference >= 0) {
          const ref = V.meta.references[V.reference];
          o = Object.assign({ camera: ref.camera, hdri: ref.hdri, rotate: ref.rotate_deg }, o);
          const data = new Uint16Array(await (await fetchOk(`api/reference/${V.reference}`)).arrayBuffer());
          const gl = V.gl;
          V.refTex = V.refTex || gl.createTexture();
          gl.bindTexture(gl.TEXTURE_2D, V.refTex);
          nearest(gl, gl.TEXTURE_2D);
          gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGB16F, V.meta.width, V.meta.height, 0, gl.RGB, gl.HALF_FLOAT, data);
          $("label-ref").textContent = ref.label + ` (${ref.hdri}, ${ref.rotate_deg} deg)`;
        } else {
          $("label-ref").textContent = "";
        }
        $("reference").value = String(V.reference);
        resizeCanvas();
      }
      if (o.camera !== undefined && o.camera !== V.camera) await loadCamera(o.camera);
      let dirty = false;
      if (o.hdri !== undefined && (!V.hdri || o.hdri !== V.hdri.id)) { await loadHdri(o.hdri); dirty = true; }
      if (o.rotate !== undefined && o.rotate !== V.rotate) { V.rotate = o.rotate; dirty = true; }
      if (o.stops !== undefined) V.stops = o.stops;
      if (o.solo !== undefined) V.solo = o.solo;
      if (o.muted !== undefined) V.muted = new Set(o.muted);
      if (dirty || !V.weights) computeWeights();
      render();
    } catch (e) {
      status(String(e.message || e), true);
      throw e;
    } finally {
      V.busy--;
    }
  };

  // A panel (0: relit, 1: ground truth) as base64 RGB bytes, rows from the top (what the
  // canvas shows).
  V.readPixels = function (panel) {
    draw();
    const gl = V.gl, m = V.meta, W = m.width, H = m.height;
    const px = new Uint8Array(W * H * 4);
    gl.readPixels((panel || 0) * W, 0, W, H, gl.RGBA, gl.UNSIGNED_BYTE, px);
    const rgb = new Uint8Array(W * H * 3);
    for (let y = 0; y < H; y++) {
      for (let x = 0; x < W; x++) {
        const s = 4 * ((H - 1 - y) * W + x), d = 3 * (y * W + x);
        rgb[d] = px[s]; rgb[d + 1] = px[s + 1]; rgb[d + 2] = px[s + 2];
      }
    }
    let bin = "";
    for (let i = 0; i < rgb.length; i += 0x8000) bin += String.fromCharCode.apply(null, rgb.subarray(i, i + 0x8000));
    return btoa(bin);
  };

  // Milliseconds per frame: n draws, each waited for (a 1-pixel readPixels), after one
  // warm-up; and the weight computation of one rotation.
  V.benchmark = function (n) {
    const gl = V.gl, one = new Uint8Array(4);
    draw(); gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, one);
    const frames = [];
    for (let i = 0; i < n; i++) {
      const t = performance.now();
      draw();
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, one);
      frames.push(performance.now() - t);
    }
    const t = performance.now();
    computeWeights();
    const weightsMs = performance.now() - t;
    frames.sort((a, b) => a - b);
    const dbg = gl.getExtension("WEBGL_debug_renderer_info");
    return { median_ms: frames[Math.floor(n / 2)], min_ms: frames[0], max_ms: frames[n - 1], weights_ms: weightsMs,
             frames: n, weights_in: V.uniformWeights ? "uniforms" : "texture", renderer: gl.getParameter(dbg ? dbg.UNMASKED_RENDERER_WEBGL : gl.RENDERER) };
  };

  // ---- UI wiring ----------------------------------------------------------------------
  function wire() {
    const m = V.meta;
    m.cameras.forEach((name, k) => $("camera").add(new Option(name, String(k))));
    m.hdris.forEach((h) => $("hdri").add(new Option(h.name, h.id)));
    m.references.forEach((r, i) => $("reference").add(new Option(`${m.cameras[r.camera]}: ${r.label} (${r.hdri}, ${r.rotate_deg} deg)`, String(i))));
    const guard = (p) => p.catch(() => {});
    $("camera").onchange = (e) => guard(V.set({ camera: parseInt(e.target.value, 10) }));
    $("hdri").onchange = (e) => guard(V.set({ hdri: e.target.value }));
    $("reference").onchange = (e) => guard(V.set({ reference: parseInt(e.target.value, 10) }));
    $("rotate").oninput = (e) => { V.rotate = parseFloat(e.target.value); computeWeights(); schedule(); };
    $("exposure").oninput = (e) => { V.stops = parseFloat(e.target.value); schedule(); };
    $("exposure-auto").onclick = () => { V.stops = 0; schedule(); };
    $("sphere").onclick = pickCondition;
    $("solo").onclick = () => { if (V.selected >= 0) { V.solo = V.solo === V.selected ? -1 : V.selected; schedule(); } };
    $("mute").onclick = () => {
      if (V.selected < 0) return;
      if (V.muted.has(V.selected)) V.muted.delete(V.selected); else V.muted.add(V.selected);
      schedule();
    };
    $("clear").onclick = () => { V.muted.clear(); V.solo = -1; schedule(); };
    $("hdri-file").onchange = async (e) => {
      const f = e.target.files[0];
      if (!f) return;
      try {
        status(`uploading ${f.name}...`);
        const r = await fetchOk(`api/hdri?name=${encodeURIComponent(f.name)}`, { method: "POST", body: f });
        const h = await r.json();
        $("hdri").add(new Option(h.name, h.id));
        await V.set({ hdri: h.id });
      } catch (err) {
        status(String(err.message || err), true);
      }
    };
    // drag on the image: one image width = 180 degrees
    const view = $("view");
    let drag = null;
    view.onpointerdown = (e) => { drag = { x: e.clientX, r: V.rotate }; view.setPointerCapture(e.pointerId); };
    view.onpointermove = (e) => {
      if (!drag) return;
      const w = view.getBoundingClientRect().width / (V.reference >= 0 ? 2 : 1);
      let r = drag.r + 180 * (e.clientX - drag.x) / w;
      r = ((r + 180) % 360 + 360) % 360 - 180;
      V.rotate = r;
      computeWeights();
      schedule();
    };
    view.onpointerup = () => { drag = null; };
  }

  async function start() {
    V.meta = await (await fetchOk("api/meta")).json();
    const m = V.meta;
    $("source").textContent = `${m.source} (stage ${m.stage}, ${m.n_conditions} conditions, ${m.width}x${m.height}` +
      (m.original_size[1] !== m.width ? ` from ${m.original_size[1]}x${m.original_size[0]}` : "") + ")";
    if (!m.hdris.length) throw new Error("no HDRI available (install Debian's blender-data or load one)");
    initGL();
    resizeCanvas();
    wire();
    const q = new URLSearchParams(location.search), s = m.start;
    const num = (k, d) => (q.has(k) ? parseFloat(q.get(k)) : d);
    V.camera = -1;
    await V.set({ camera: num("camera", s.camera), hdri: q.get("hdri") || s.hdri, rotate: num("rotate", s.rotate),
                  stops: num("stops", 0), reference: num("reference", -1) });
  }

  V.ready = start().then(() => true, (e) => { status(String(e.message || e), true); return false; });
})();
