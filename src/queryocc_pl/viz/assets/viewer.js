/* The queryocc 3D viewer over the scene its page embeds (the JSON of #queryocc-scene, written
 * by queryocc_pl/viz/scene_page.py): a keyframe slider with a play button, the cameras of the
 * panels kept in step, the legend's toggles kept while the keyframe changes. Each trace's data
 * of a keyframe is decoded from plotly.js's {dtype, bdata} form; voxel faces are meshed here
 * (meshFromQuads: the corners and winding of volume_scene.quads_mesh). */
/* global Plotly */
(function () {
  const DATA = JSON.parse(document.getElementById('queryocc-scene').textContent);
  const gd = document.getElementById('queryocc-plot');
  const slider = document.getElementById('queryocc-keyframe');
  const label = document.getElementById('queryocc-label');
  const play = document.getElementById('queryocc-play');
  const n = DATA.frames.length;
  let current = 0, timer = null, syncing = false, pending = Promise.resolve();
  const TYPES = {f4: Float32Array, u1: Uint8Array, u2: Uint16Array, i4: Int32Array,
                 u4: Uint32Array};
  // (axis, sign) of each face direction id: volume_scene.FACE_DIRECTIONS, as the page embeds it
  const DIRS = DATA.face_directions;

  function decode(value) {
    const text = atob(value.bdata);
    const bytes = new Uint8Array(text.length);
    for (let i = 0; i < text.length; i++) { bytes[i] = text.charCodeAt(i); }
    return new TYPES[value.dtype](bytes.buffer);
  }
  function decodeAll(value) {
    if (Array.isArray(value)) { return value.map(decodeAll); }
    if (value === null || typeof value !== 'object') { return value; }
    if (typeof value.bdata === 'string' && typeof value.dtype === 'string') {
      return decode(value);
    }
    const out = {};
    Object.keys(value).forEach(function (key) { out[key] = decodeAll(value[key]); });
    return out;
  }
  // the mesh of visible voxel faces: corners 0, u, u+v, v of each face (volume_scene.face_corners),
  // triangles (0, 1, 2) and (0, 2, 3), corners shared
  function meshFromQuads(cells, dirs, grid) {
    const ny = grid.shape[1], nz = grid.shape[2], NY = ny + 1, NZ = nz + 1;
    const f = cells.length, ids = new Map(), xs = [], ys = [], zs = [];
    const I = new Uint32Array(2 * f), J = new Uint32Array(2 * f), K = new Uint32Array(2 * f);
    const corner = [0, 0, 0, 0], p = [0, 0, 0];
    for (let q = 0; q < f; q++) {
      const cell = cells[q];
      const iz = cell % nz, iy = Math.floor(cell / nz) % ny, ix = Math.floor(cell / (ny * nz));
      const axis = DIRS[dirs[q]][0], sign = DIRS[dirs[q]][1];
      let u = (axis + 1) % 3, v = (axis + 2) % 3;
      if (sign < 0) { const t = u; u = v; v = t; }
      for (let m = 0; m < 4; m++) {
        p[0] = ix; p[1] = iy; p[2] = iz;
        if (sign > 0) { p[axis] += 1; }
        if (m === 1 || m === 2) { p[u] += 1; }
        if (m === 2 || m === 3) { p[v] += 1; }
        const key = (p[0] * NY + p[1]) * NZ + p[2];
        let id = ids.get(key);
        if (id === undefined) {
          id = xs.length;
          ids.set(key, id);
          xs.push(grid.lower[0] + p[0] * grid.size);
          ys.push(grid.lower[1] + p[1] * grid.size);
          zs.push(grid.lower[2] + p[2] * grid.size);
        }
        corner[m] = id;
      }
      I[q] = corner[0]; J[q] = corner[1]; K[q] = corner[2];
      I[f + q] = corner[0]; J[f + q] = corner[2]; K[f + q] = corner[3];
    }
    return {x: Float32Array.from(xs), y: Float32Array.from(ys), z: Float32Array.from(zs),
            i: I, j: J, k: K};
  }
  function traceData(update) {
    const out = decodeAll(update);
    if (out.quads) {
      Object.assign(out, meshFromQuads(out.quads.cells, out.quads.dirs,
                                       DATA.grids[out.quads.grid]));
      delete out.quads;
    }
    return out;
  }

  function traces(k) {
    const frame = DATA.frames[k].traces;
    return DATA.traces.map(function (base, i) {
      const update = traceData(frame[i]);
      const out = Object.assign({}, base, update);
      if (base.marker || update.marker) {
        out.marker = Object.assign({}, base.marker || {}, update.marker || {});
      }
      if (gd.data && gd.data[i] && gd.data[i].visible !== undefined) {
        out.visible = gd.data[i].visible;  // keep the legend's toggles
      }
      return out;
    });
  }
  function layout(k) {
    const out = JSON.parse(JSON.stringify(DATA.layout));
    out.title = {text: DATA.frames[k].title, x: 0.01, font: {size: 13}};
    DATA.scenes.forEach(function (s) {
      if (gd.layout && gd.layout[s] && gd.layout[s].camera) {
        out[s].camera = JSON.parse(JSON.stringify(gd.layout[s].camera));
      }
    });
    return out;
  }
  function show(k) {
    k = Math.max(0, Math.min(n - 1, Math.round(k)));
    current = k;
    slider.value = String(k);
    label.textContent = 'keyframe ' + (k + 1) + ' / ' + n + '  ' + DATA.frames[k].token;
    gd.dataset.rendered = '';
    pending = pending.then(function () {
      return Plotly.react(gd, traces(k), layout(k), DATA.config);
    }).then(function () {
      if (current === k) { gd.dataset.rendered = String(k); }
    });
    return pending;
  }
  function stop() {
    if (timer !== null) { clearInterval(timer); timer = null; }
    play.innerHTML = '&#9654; play';
  }
  slider.addEventListener('input', function () { stop(); show(Number(slider.value)); });
  play.addEventListener('click', function () {
    if (timer !== null) { stop(); return; }
    if (current >= n - 1) { show(0); }
    play.innerHTML = '&#10074;&#10074; pause';
    timer = setInterval(function () {
      if (current >= n - 1) { stop(); } else { show(current + 1); }
    }, DATA.interval_ms);
  });
  show(0).then(function () {
    gd.on('plotly_relayout', function (event) {
      if (syncing || DATA.scenes.length < 2) { return; }
      const moved = DATA.scenes.find(function (s) { return event[s + '.camera']; });
      if (!moved) { return; }
      const update = {};
      DATA.scenes.forEach(function (s) {
        if (s !== moved) { update[s + '.camera'] = event[moved + '.camera']; }
      });
      syncing = true;
      Plotly.relayout(gd, update).then(function () { syncing = false; });
    });
  });
  window.queryoccViewer = {show: show, count: n, meshFromQuads: meshFromQuads,
                           current: function () { return current; }};
})();
