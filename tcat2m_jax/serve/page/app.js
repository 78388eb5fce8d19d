// The tcat2m serve page: a form over POST /api/generate and /api/edit, and a three.js viewer
// that plays the returned joints [T, J, 3] (metres, y up) as bones on a ground plane.
import * as THREE from "three";
import { OrbitControls } from "/assets/OrbitControls.js";

// One flat (unlit) colour per kinematic chain: legs, spine, arms. The browser test looks for
// these colours in a screenshot.
const PALETTE = ["#e4572e", "#2e86ab", "#f3a712", "#3bb273", "#8e44ad"];
const $ = (id) => document.getElementById(id);

const state = {
  info: null, motion: null, sample: 0, frame: 0, playing: true, clock: 0, bones: [], spheres: [],
};
window.tcat2m = { state, palette: PALETTE };

function setStatus(text, kind) {
  $("status").textContent = text;
  if (kind) document.body.dataset.state = kind;
}

// -- API -----------------------------------------------------------------------------------

async function api(path, body) {
  const response = await fetch(path, body === undefined ? {} : {
    method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
  });
  const doc = await response.json();
  if (!response.ok) throw new Error(`${response.status}: ${doc.error}`);
  return doc;
}

function decode(array) {  // {"dtype": "float32", "shape", "data": base64} -> Float32Array
  const text = atob(array.data);
  const bytes = new Uint8Array(text.length);
  for (let i = 0; i < text.length; i++) bytes[i] = text.charCodeAt(i);
  return { shape: array.shape, data: new Float32Array(bytes.buffer) };
}

// -- scene ---------------------------------------------------------------------------------

const box = $("canvas-box");
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio);
box.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color("#f2f2f2");
const camera = new THREE.PerspectiveCamera(45, 1, 0.05, 100);
camera.position.set(3.2, 2.0, 4.2);
const controls = new OrbitControls(camera, renderer.domElement);
controls.target.set(0, 0.9, 0);
controls.update();
// The ground: a 60 m plane with a checkerboard of 1 m squares.
const checker = new THREE.DataTexture(new Uint8Array([
  216, 216, 216, 255, 232, 232, 232, 255, 232, 232, 232, 255, 216, 216, 216, 255]), 2, 2);
checker.colorSpace = THREE.SRGBColorSpace;
checker.wrapS = checker.wrapT = THREE.RepeatWrapping;
checker.magFilter = THREE.NearestFilter;
checker.repeat.set(30, 30);
checker.needsUpdate = true;
const ground = new THREE.Mesh(new THREE.PlaneGeometry(60, 60),
                              new THREE.MeshBasicMaterial({ map: checker }));
ground.rotation.x = -Math.PI / 2;
scene.add(ground);
const skeleton = new THREE.Group();
skeleton.visible = false;  // until there is a motion
scene.add(skeleton);
Object.assign(window.tcat2m, { camera, renderer, controls });

function resize() {
  const { clientWidth: w, clientHeight: h } = box;
  renderer.setSize(w, h, false);
  camera.aspect = w / Math.max(h, 1);
  camera.updateProjectionMatrix();
}
new ResizeObserver(resize).observe(box);

function buildSkeleton(info) {  // one cylinder per bone, one sphere per joint, chain colours
  skeleton.clear();
  state.bones = [];
  state.spheres = [];
  const colour = new Array(info.joints).fill(PALETTE[2]);
  info.chains.forEach((chain, k) => chain.slice(1).forEach((j) => {
    colour[j] = PALETTE[k % PALETTE.length];
  }));
  const boneGeometry = new THREE.CylinderGeometry(0.022, 0.022, 1, 10);
  const jointGeometry = new THREE.SphereGeometry(0.035, 12, 8);
  info.parents.forEach((parent, j) => {
    const material = new THREE.MeshBasicMaterial({ color: colour[j] });
    const sphere = new THREE.Mesh(jointGeometry, material);
    skeleton.add(sphere);
    state.spheres.push(sphere);
    if (parent >= 0) {
      const bone = new THREE.Mesh(boneGeometry, material);
      skeleton.add(bone);
      state.bones.push({ mesh: bone, joint: j, parent });
    }
  });
}

const UP = new THREE.Vector3(0, 1, 0);
const a = new THREE.Vector3();
const b = new THREE.Vector3();

function joint(t, j, out) {
  const { data, shape } = state.motion.joints;
  const i = (t * shape[1] + j) * 3;
  return out.set(data[i], data[i + 1] - state.motion.floor, data[i + 2]);
}

// The camera follows the pelvis over the ground (the user's orbit is kept): the target moves
// to the pelvis and the camera by the same step.
const step = new THREE.Vector3();
function follow(pelvis) {
  step.set(pelvis.x - controls.target.x, 0, pelvis.z - controls.target.z);
  controls.target.add(step);
  camera.position.add(step);
}

function pose(t) {
  state.spheres.forEach((s, j) => joint(t, j, s.position));
  for (const { mesh, joint: j, parent } of state.bones) {
    joint(t, parent, a);
    joint(t, j, b);
    const length = a.distanceTo(b);
    mesh.position.addVectors(a, b).multiplyScalar(0.5);
    mesh.scale.set(1, Math.max(length, 1e-4), 1);
    mesh.quaternion.setFromUnitVectors(UP, b.sub(a).normalize());
  }
  follow(state.spheres[0].position);
  $("frame").value = String(t);
  $("frame-label").textContent = `${t + 1} / ${state.motion.length}`;
  document.body.dataset.frame = String(t);
}

function show(doc, sample) {
  const s = doc.samples[sample];
  const joints = decode(s.joints);
  let floor = Infinity;  // the lowest joint of the whole motion stands on the ground
  for (let i = 1; i < s.length * joints.shape[1] * 3; i += 3) floor = Math.min(floor, joints.data[i]);
  state.motion = { doc, joints, length: s.length, floor };
  state.sample = sample;
  state.frame = 0;
  state.clock = 0;
  $("frame").max = String(s.length - 1);
  $("frame").disabled = false;
  $("play").disabled = false;
  $("edit-box").disabled = false;
  $("edit-end").max = $("edit-start").max = String(s.length);
  const links = $("downloads");
  links.hidden = false;
  links.querySelectorAll("a").forEach((el) => el.remove());
  for (const [fmt, url] of Object.entries(s.downloads)) {
    const link = document.createElement("a");
    link.href = url;
    link.textContent = fmt.toUpperCase().replace(".NPY", " .npy");
    link.download = "";
    links.appendChild(link);
  }
  pose(0);
  skeleton.visible = true;
  state.playing = true;
  $("play").textContent = "Pause";
  document.body.dataset.state = "playing";
}

function showSamples(doc) {
  const select = $("sample");
  select.innerHTML = "";
  doc.samples.forEach((s, i) => select.add(new Option(`sample ${i + 1} (${s.length} frames)`, i)));
  select.hidden = doc.samples.length < 2;
  show(doc, 0);
}

let last = performance.now();
function loop(now) {
  requestAnimationFrame(loop);
  const dt = (now - last) / 1000;
  last = now;
  if (state.motion && state.playing) {
    state.clock += dt * state.motion.doc.fps;
    const t = Math.floor(state.clock) % state.motion.length;
    if (t !== state.frame) {
      state.frame = t;
      pose(t);
    }
  }
  controls.update();
  renderer.render(scene, camera);
}

// -- controls ------------------------------------------------------------------------------

async function run(label, request) {
  const buttons = [$("generate"), $("edit")];
  buttons.forEach((el) => { el.disabled = true; });
  setStatus(`${label} ...`, "loading");
  const t0 = performance.now();
  try {
    const doc = await request();
    showSamples(doc);
    const s = doc.samples[0];
    setStatus(`"${doc.prompt}": ${s.length} frames${s.estimated_length ? " (estimated)" : ""}, `
              + `seed ${doc.seed}, cond_scale ${doc.cond_scale}; model ${doc.seconds.toFixed(2)} s, `
              + `total ${((performance.now() - t0) / 1000).toFixed(2)} s`, "playing");
  } catch (error) {
    setStatus(String(error.message || error), "error");
  } finally {
    buttons.forEach((el) => { el.disabled = false; });
  }
}

$("generate-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const body = {
    prompt: $("prompt").value,
    length: $("estimate").checked ? "estimate" : Number($("length").value),
    seed: $("random-seed").checked ? null : Number($("seed").value),
    cond_scale: Number($("cond-scale").value),
    num_samples: Number($("samples").value),
  };
  run("generating", () => api("/api/generate", body));
});

$("edit").addEventListener("click", () => {
  const m = state.motion;
  const body = {
    prompt: $("edit-prompt").value,
    start: Number($("edit-start").value),
    end: Number($("edit-end").value),
    motion: { id: m.doc.id, sample: state.sample },
    seed: $("random-seed").checked ? null : Number($("seed").value),
    cond_scale: Number($("cond-scale").value),
  };
  run(`editing frames ${body.start}-${body.end}`, () => api("/api/edit", body));
});

$("range-here").addEventListener("click", () => {
  $("edit-start").value = String(state.frame);
  $("edit-end").value = String(Math.min(state.motion.length, state.frame + 40));
});

$("play").addEventListener("click", () => {
  state.playing = !state.playing;
  state.clock = state.frame;
  $("play").textContent = state.playing ? "Pause" : "Play";
  document.body.dataset.state = state.playing ? "playing" : "paused";
});

$("frame").addEventListener("input", () => {
  state.playing = false;
  $("play").textContent = "Play";
  document.body.dataset.state = "paused";
  state.frame = Number($("frame").value);
  state.clock = state.frame;
  pose(state.frame);
});

$("sample").addEventListener("change", () => show(state.motion.doc, Number($("sample").value)));

// -- start ---------------------------------------------------------------------------------

async function start() {
  resize();
  requestAnimationFrame(loop);
  try {
    const info = await api("/api/health");
    state.info = info;
    buildSkeleton(info);
    $("run").textContent = info.run;
    $("length").step = String(info.length.multiple_of);
    $("length").min = String(info.length.min);
    $("length").max = String(info.length.max);
    $("cond-scale").value = String(info.cond_scale.default);
    $("cond-scale").max = String(info.cond_scale.max);
    $("samples").max = String(info.limits.max_samples);
    $("estimate").disabled = !info.length.estimate;
    $("prompt").maxLength = info.limits.max_prompt_chars;
    setStatus(`ready: ${info.dataset} skeleton, ${info.length.min}-${info.length.max} frames `
              + `at ${info.fps} fps`, "ready");
  } catch (error) {
    setStatus(`cannot reach the server: ${error.message || error}`, "error");
  }
}
start();
