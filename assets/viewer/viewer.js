// The offline viewer of one bake (`obscurance view OUT_DIR`). Bundled with three.js into one
// classic script by scripts/setup (esbuild, IIFE), so the page works from file:// where
// Chromium refuses ES modules. Everything the page shows is embedded in it by `view`:
//   <script id="obscurance-glb" type="application/octet-stream">  scene.glb, base64
//   <script id="obscurance-report" type="application/json">       report.json
//   <script id="obscurance-lightmap" type="text/plain">             lightmap.png as a data: URL
//   <script id="obscurance-lit" type="text/plain">                  lightmap-lit.png as a data: URL
// Nothing is fetched. The URL query fixes the view: ?ao=0|1&mode=ao|lit|base|lightmap
// &camera=default|front|back|left|right|top|x,y,z[&target=x,y,z]&panel=0|1. When done rendering the page
// sets document.title to start with "ready" (or "error") and <body data-state>.

import * as THREE from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';

const MODES = ['ao', 'lit', 'base', 'lightmap'];

function embedded(id) {
  const el = document.getElementById(id);
  return el ? el.textContent.trim() : '';
}

function base64ToBytes(b64) {
  // atob on a 35 MB string is fine in Chromium; a chunked decode keeps peak memory lower.
  const bin = atob(b64);
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out;
}

function parseQuery() {
  const q = new URLSearchParams(window.location.search);
  const mode = MODES.includes(q.get('mode')) ? q.get('mode') : 'ao';
  return {
    ao: q.get('ao') !== '0',
    mode,
    camera: q.get('camera') || 'default',
    target: q.get('target'),
    panel: q.get('panel') !== '0',
  };
}

function parseVec(s) {
  if (!s) return null;
  const v = s.split(',').map(Number);
  return v.length === 3 && v.every(Number.isFinite) ? new THREE.Vector3(...v) : null;
}

// w × (soft ambient + key light), the same shading as render.png; w shown as its value (no
// transfer curve), the AO convention. Lit mode shows I(P) × exposure, sRGB-encoded.
const vertexShader = `
  varying vec3 vNormal;
  varying vec2 vUv;
  varying vec3 vColor;
  #ifdef USE_BAKEUV
  attribute vec2 bakeuv;
  #endif
  #ifdef USE_BAKECOLOR
  attribute vec3 bakecolor;
  #endif
  void main() {
    vNormal = normalize(normalMatrix * normal);
    #ifdef USE_BAKEUV
    vUv = bakeuv;
    #else
    vUv = vec2(0.0);
    #endif
    #ifdef USE_BAKECOLOR
    vColor = bakecolor;
    #else
    vColor = vec3(1.0);
    #endif
    gl_Position = projectionMatrix * modelViewMatrix * vec4(position, 1.0);
  }`;

const fragmentShader = `
  uniform sampler2D bakeMap;
  uniform sampler2D litMap;
  uniform float useMap;
  uniform float useAo;
  uniform float lit;
  uniform float exposure;
  uniform vec3 keyDir;
  varying vec3 vNormal;
  varying vec2 vUv;
  varying vec3 vColor;
  float srgbDecode(float c) { return c <= 0.04045 ? c / 12.92 : pow((c + 0.055) / 1.055, 2.4); }
  float srgbEncode(float c) {
    c = clamp(c, 0.0, 1.0);
    return c <= 0.0031308 ? 12.92 * c : 1.055 * pow(c, 1.0 / 2.4) - 0.055;
  }
  void main() {
    vec3 n = normalize(vNormal);
    if (!gl_FrontFacing) n = -n;
    if (lit > 0.5) {
      vec3 c;
      if (useMap > 0.5) {
        vec3 s = texture2D(litMap, vUv).rgb;
        c = vec3(srgbDecode(s.r), srgbDecode(s.g), srgbDecode(s.b));
      } else {
        c = vColor * exposure;
      }
      gl_FragColor = vec4(srgbEncode(c.r), srgbEncode(c.g), srgbEncode(c.b), 1.0);
      return;
    }
    float w = useMap > 0.5 ? texture2D(bakeMap, vUv).r : vColor.r;
    if (useAo < 0.5) w = 1.0;
    float key = 0.6 + 0.4 * max(dot(n, normalize(keyDir)), 0.0);
    gl_FragColor = vec4(vec3(w * key), 1.0);
  }`;

function main() {
  const state = parseQuery();
  const report = JSON.parse(embedded('obscurance-report') || '{}');
  const lightmapUrl = embedded('obscurance-lightmap');
  const litUrl = embedded('obscurance-lit');
  const exposure = (report.lighting && report.lighting.preview_exposure) || 1.0;
  const hasLit = !!report.shadow;

  const canvas = document.getElementById('view');
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x14171f);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x555555, 1.7));
  const sun = new THREE.DirectionalLight(0xffffff, 0.7);
  scene.add(sun);
  const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 1000);
  const controls = new OrbitControls(camera, canvas);
  controls.enableDamping = false;

  const lightmapImg = document.getElementById('lightmap');
  if (lightmapUrl) lightmapImg.src = lightmapUrl;

  const meshes = [];
  let litTexture = null;
  const bounds = new THREE.Box3();

  function resize() {
    const w = window.innerWidth, h = window.innerHeight;
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
  }

  function frame(name) {
    const centre = bounds.getCenter(new THREE.Vector3());
    const size = bounds.getSize(new THREE.Vector3());
    const radius = Math.max(size.length() * 0.5, 1e-6);
    const dirs = {
      default: [0.55, 0.5, 1.0], front: [0, 0, 1], back: [0, 0, -1], left: [-1, 0, 0],
      right: [1, 0, 0], top: [0, 1, 0.0001],
    };
    const eye = parseVec(name);
    const target = parseVec(state.target) || centre;
    if (eye) {
      camera.position.copy(eye);
    } else {
      const d = new THREE.Vector3(...(dirs[name] || dirs.default)).normalize();
      const dist = radius / Math.sin(THREE.MathUtils.degToRad(camera.fov * 0.5)) * 1.02;
      camera.position.copy(centre).addScaledVector(d, dist);
    }
    camera.near = radius * 1e-3;
    camera.far = radius * 100 + camera.position.distanceTo(target);
    camera.updateProjectionMatrix();
    controls.target.copy(target);
    controls.update();
  }

  function apply() {
    const three = state.mode !== 'lightmap';
    canvas.style.display = three ? 'block' : 'none';
    lightmapImg.parentElement.style.display = three ? 'none' : 'flex';
    document.getElementById('no-lightmap').style.display =
      !three && !lightmapUrl ? 'block' : 'none';
    for (const m of meshes) {
      if (state.mode === 'base') {
        m.mesh.material = m.original;
        for (const mat of [].concat(m.original)) {
          if (mat.aoMap) mat.aoMapIntensity = state.ao ? m.aoIntensity : 0;
          if (m.hasColor) mat.vertexColors = state.ao;
          mat.needsUpdate = true;
        }
      } else {
        m.mesh.material = m.bake;
        m.bake.uniforms.useAo.value = state.ao ? 1 : 0;
        m.bake.uniforms.lit.value = state.mode === 'lit' && hasLit ? 1 : 0;
      }
    }
    for (const el of document.querySelectorAll('[data-mode]')) {
      el.classList.toggle('on', el.dataset.mode === state.mode);
    }
    document.getElementById('ao').checked = state.ao;
    // A per-vertex --lights bake's GLB carries the lit result as COLOR_0, not w.
    const vertexLit = report.mode === 'vertex' && hasLit;
    document.getElementById('lit-note').textContent =
      state.mode === 'lit' && !hasLit ? 'no lights in this bake (bake with --lights)'
        : state.mode === 'ao' && vertexLit ? 'this per-vertex bake stores the lit result in COLOR_0: shown here times the key light'
          : '';
    const q = new URLSearchParams(window.location.search);
    q.set('ao', state.ao ? '1' : '0');
    q.set('mode', state.mode);
    try { history.replaceState(null, '', '?' + q.toString()); } catch (e) { /* file:// */ }
    render();
  }

  function render() {
    sun.position.copy(camera.position).add(new THREE.Vector3(1, 2, 1).multiplyScalar(
      camera.position.distanceTo(controls.target) * 0.5));
    const key = new THREE.Vector3(0.4, 1.0, 0.6).normalize().transformDirection(camera.matrixWorldInverse);
    for (const m of meshes) m.bake.uniforms.keyDir.value.copy(key);
    renderer.render(scene, camera);
  }

  function figures() {
    const rows = [];
    const add = (k, v) => { if (v !== undefined && v !== null && v !== '') rows.push([k, v]); };
    const num = (x, d) => (typeof x === 'number' ? x.toLocaleString('en', { maximumFractionDigits: d }) : x);
    add('scene', report.scene);
    add('mode', report.mode + (report.lightmap ? ` ${report.lightmap.width}×${report.lightmap.height}` : ''));
    if (report.lightmap && report.lightmap.pages > 1) {
      add('lightmap pages', `${report.lightmap.pages} (lightmap-K.png; the lightmap view shows page 0)`);
    }
    add('triangles', num(report.triangles, 0));
    add('patches', num(report.patches, 0));
    add('rays', num(report.rays_traced, 0));
    const p = report.params || {};
    const b = p.bake || {};
    add('L_max', num(p.lmax_used, 4));
    add('ρ', b.rho && (b.rho.kind || JSON.stringify(b.rho)));
    add('samples / patch', report.samples_per_patch && num(report.samples_per_patch.mean, 1));
    add('w range', report.w && `${num(report.w.min, 3)} … ${num(report.w.max, 3)} (mean ${num(report.w.mean, 3)})`);
    const l = report.lighting;
    if (l) {
      const rgb = (v) => '[' + v.map((x) => num(x, 4)).join(', ') + ']';
      add('ambient term I_A·w', `${rgb(l.ambient_term.min)} … ${rgb(l.ambient_term.max)}`);
      add('direct term I_S·(1+w)', `${rgb(l.direct_term.min)} … ${rgb(l.direct_term.max)}`);
      add('lit exposure', `×${num(l.preview_exposure, 3)} (${num(l.preview_exposure_stops, 2)} stops)`);
    }
    add('time', report.timings && `${num(report.timings.total, 2)} s`);
    add('Mrays/s', num(report.mrays_per_s, 2));
    add('backend', report.backend && report.backend.description);
    const table = document.getElementById('figures');
    for (const [k, v] of rows) {
      const tr = document.createElement('tr');
      const th = document.createElement('th');
      const td = document.createElement('td');
      th.textContent = k;
      td.textContent = String(v);
      tr.append(th, td);
      table.append(tr);
    }
    for (const w of report.warnings || []) {
      const li = document.createElement('li');
      li.textContent = w;
      document.getElementById('warnings').append(li);
    }
  }

  function done(ok, msg) {
    document.body.dataset.state = ok ? 'ready' : 'error';
    document.title = (ok ? 'ready: ' : 'error: ') + (report.scene || 'obscurance');
    if (msg) document.getElementById('status').textContent = msg;
  }

  // Controls.
  for (const el of document.querySelectorAll('[data-mode]')) {
    el.addEventListener('click', () => { state.mode = el.dataset.mode; apply(); });
  }
  document.getElementById('ao').addEventListener('change', (e) => { state.ao = e.target.checked; apply(); });
  controls.addEventListener('change', render);
  window.addEventListener('resize', () => { resize(); render(); });
  window.addEventListener('keydown', (e) => {
    if (e.key === 'a') { state.ao = !state.ao; apply(); }
    const i = '1234'.indexOf(e.key);
    if (i >= 0) { state.mode = MODES[i]; apply(); }
  });
  figures();
  if (!state.panel) document.getElementById('panel').style.display = 'none';
  resize();

  const b64 = embedded('obscurance-glb');
  if (!b64) { done(false, 'no scene.glb embedded'); return; }
  const bytes = base64ToBytes(b64);
  const loader = new GLTFLoader();
  loader.parse(bytes.buffer, '', (gltf) => {
    const setup = [];
    gltf.scene.traverse((o) => {
      if (!o.isMesh) return;
      const mats = [].concat(o.material);
      const aoMat = mats.find((m) => m.aoMap);
      const geom = o.geometry;
      const entry = {
        mesh: o,
        original: o.material,
        aoIntensity: aoMat ? aoMat.aoMapIntensity : 1,
        hasColor: !!geom.attributes.color,
      };
      const defines = {};
      let map = null;
      if (aoMat) {
        map = aoMat.aoMap;
        const name = map.channel > 0 ? `uv${map.channel}` : 'uv';
        if (geom.attributes[name]) {
          geom.setAttribute('bakeuv', geom.attributes[name]);
          defines.USE_BAKEUV = '';
        } else {
          map = null;
        }
      }
      if (!map && geom.attributes.color) {
        geom.setAttribute('bakecolor', geom.attributes.color);
        defines.USE_BAKECOLOR = '';
      }
      if (!geom.attributes.normal) geom.computeVertexNormals();
      if (map && litUrl && !litTexture) {
        litTexture = new THREE.TextureLoader().load(litUrl, () => render());
        litTexture.flipY = false;
        litTexture.colorSpace = THREE.NoColorSpace;
      }
      entry.bake = new THREE.ShaderMaterial({
        defines,
        uniforms: {
          bakeMap: { value: map },
          litMap: { value: litTexture },
          useMap: { value: map ? 1 : 0 },
          useAo: { value: 1 },
          lit: { value: 0 },
          exposure: { value: exposure },
          keyDir: { value: new THREE.Vector3(0, 1, 0) },
        },
        vertexShader,
        fragmentShader,
        // Faces turned away are looked through, as in render.png: a closed room shows inside.
        side: THREE.FrontSide,
      });
      meshes.push(entry);
      setup.push(entry);
    });
    scene.add(gltf.scene);
    gltf.scene.updateMatrixWorld(true);
    bounds.setFromObject(gltf.scene);
    if (bounds.isEmpty()) bounds.set(new THREE.Vector3(-1, -1, -1), new THREE.Vector3(1, 1, 1));
    frame(state.camera);
    apply();
    // Textures decode asynchronously: render again once they are in, then report ready.
    const pending = [];
    for (const m of meshes) {
      const t = m.bake.uniforms.bakeMap.value;
      if (t && t.source && t.source.data == null) pending.push(t);
    }
    const finish = () => {
      render();
      requestAnimationFrame(() => { render(); done(true, ''); });
    };
    const wait = (n) => {
      if (n > 200 || pending.every((t) => t.source.data != null) &&
          (!litTexture || litTexture.image)) finish();
      else setTimeout(() => wait(n + 1), 20);
    };
    wait(0);
  }, (err) => {
    console.error(err);
    done(false, `could not read scene.glb: ${err && err.message ? err.message : err}`);
  });
}

main();
