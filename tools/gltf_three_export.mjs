// Writes GLBs with three.js's GLTFExporter (a glTF writer that is not nsdp's), for the ignored Rust test
// `parses_foreign_files` to read and rewrite, and tools/gltf_check.mjs to validate the rewrites.
//
//   npm install --prefix /tmp/gltfcheck three gltf-validator
//   NODE_PATH=/tmp/gltfcheck/node_modules node tools/gltf_three_export.mjs /tmp/gltfcheck/foreign
import { mkdirSync, writeFileSync } from "node:fs";
import { join } from "node:path";

const out = process.argv[2];
if (!out || out === "--help") {
  console.log("usage: NODE_PATH=<dir>/node_modules node tools/gltf_three_export.mjs OUT_DIR");
  process.exit(out ? 0 : 2);
}
// GLTFExporter reads its blobs with the DOM's FileReader, which node lacks.
globalThis.FileReader ??= class FileReader {
  readAsArrayBuffer(blob) {
    blob.arrayBuffer().then((b) => { this.result = b; this.onloadend?.(); });
  }
  readAsDataURL(blob) {
    blob.arrayBuffer().then((b) => {
      this.result = `data:application/octet-stream;base64,${Buffer.from(b).toString("base64")}`;
      this.onloadend?.();
    });
  }
};
const modules = process.env.NODE_PATH ?? "node_modules";
const THREE = await import(`${modules}/three/build/three.module.js`);
const { GLTFExporter } = await import(`${modules}/three/examples/jsm/exporters/GLTFExporter.js`);

mkdirSync(out, { recursive: true });
const scene = new THREE.Scene();
const group = new THREE.Group();
group.position.set(1, 2, 3);
group.rotation.set(0.3, 0.7, -0.2);
group.scale.set(2, 2, 2);
scene.add(group);
const knot = new THREE.Mesh(new THREE.TorusKnotGeometry(1, 0.3, 64, 8), new THREE.MeshStandardMaterial({ color: 0x8844aa }));
knot.name = "knot";
group.add(knot);
const box = new THREE.Mesh(new THREE.BoxGeometry(1, 1, 1), knot.material);
box.position.set(-3, 0, 0);
group.add(box);
const glb = await new GLTFExporter().parseAsync(scene, { binary: true });
writeFileSync(join(out, "three_scene.glb"), Buffer.from(glb));
const json = await new GLTFExporter().parseAsync(scene, { binary: false });
writeFileSync(join(out, "three_scene.gltf"), JSON.stringify(json));
console.log(`wrote ${out}/three_scene.glb and .gltf`);
