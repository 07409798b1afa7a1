// Checks glTF/GLB files nsdp wrote with the Khronos glTF-Validator and three.js's GLTFLoader (node, no browser).
//
//   npm install --prefix /tmp/gltfcheck gltf-validator three
//   NSDP_GLTF_SAMPLES=/tmp/gltfcheck/out cargo test --release -p nsdp-geom -- --ignored write_gltf_samples
//   NODE_PATH=/tmp/gltfcheck/node_modules node tools/gltf_check.mjs /tmp/gltfcheck/out/*.gl*
//
// Prints, per file, the validator's error/warning counts and messages and what GLTFLoader built (meshes,
// vertices, morph targets, animations). Exits 1 if the validator reports an error or the loader fails.
// Optional: not part of CI (it needs packages from npm).
import { readFileSync } from "node:fs";
import { createRequire } from "node:module";
import { basename, dirname, join } from "node:path";

if (process.argv.length < 3 || process.argv.includes("--help")) {
  console.log("usage: NODE_PATH=<dir>/node_modules node tools/gltf_check.mjs FILE.glb|FILE.gltf ...");
  process.exit(process.argv.includes("--help") ? 0 : 2);
}
const require = createRequire(process.env.NODE_PATH ? process.env.NODE_PATH + "/" : import.meta.url);
const validator = require("gltf-validator");
const modules = process.env.NODE_PATH ?? "node_modules";
const { GLTFLoader } = await import(`${modules}/three/examples/jsm/loaders/GLTFLoader.js`);
const { Box3 } = await import(`${modules}/three/build/three.module.js`);

// three's FileLoader (used for data: URIs) reports progress with a DOM event node lacks.
globalThis.ProgressEvent ??= class ProgressEvent extends Event {
  constructor(type, init = {}) {
    super(type);
    Object.assign(this, init);
  }
};

// GLTFLoader looks for createImageBitmap on `self`; textures then fail to load (no DOM) and are skipped.
globalThis.self ??= globalThis;

let failed = false;
for (const file of process.argv.slice(2)) {
  const bytes = new Uint8Array(readFileSync(file));
  const report = await validator.validateBytes(bytes, { maxIssues: 50, externalResourceFunction: (uri) => Promise.resolve(new Uint8Array(readFileSync(join(dirname(file), decodeURIComponent(uri))))) });
  const { numErrors, numWarnings, messages } = report.issues;
  console.log(`${basename(file)}: validator ${numErrors} errors, ${numWarnings} warnings`);
  for (const m of messages.filter((m) => m.severity <= 1)) console.log(`  ${m.severity ? "warning" : "error"} ${m.code} ${m.pointer}: ${m.message}`);
  if (numErrors > 0) failed = true;
  try {
    const gltf = await new GLTFLoader().parseAsync(bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength), "");
    const meshes = [];
    gltf.scene.traverse((o) => { if (o.isMesh) meshes.push(o); });
    const desc = meshes.map((m) => `${m.geometry.attributes.position.count} vertices, ${(m.geometry.morphAttributes.position ?? []).length} targets${m.morphTargetDictionary ? " " + Object.keys(m.morphTargetDictionary).slice(0, 2).join(",") : ""}`);
    const anims = gltf.animations.map((a) => `${a.name}: ${a.tracks.map((t) => `${t.name} ${t.times.length} keys ${t.getInterpolation() === 2300 ? "STEP" : t.getInterpolation()}`).join("; ")}`);
    console.log(`  three.js: ${meshes.length} meshes [${desc.join(" | ")}], animations [${anims.join(" | ")}]`);
    gltf.scene.updateMatrixWorld(true);
    const box = new Box3().setFromObject(gltf.scene, true);
    const f = (v) => [v.x, v.y, v.z].map((x) => x.toFixed(5)).join(", ");
    console.log(`  three.js world bounds: [${f(box.min)}] .. [${f(box.max)}]`);
  } catch (e) {
    console.log(`  three.js failed: ${e.message ?? e}`);
    failed = true;
  }
}
process.exit(failed ? 1 : 0);
