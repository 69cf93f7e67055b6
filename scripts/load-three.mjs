#!/usr/bin/env node
// Load a GLB with three.js's GLTFLoader in node and print what it built as JSON:
// node/mesh/material names and counts, animations, and per material whether it has an
// aoMap (occlusionTexture) and which UV channel it reads, per mesh whether it has vertex colours.
//
// Usage: node scripts/load-three.mjs FILE.glb
// Exit status: 0 = loaded, 1 = the loader failed, 2 = usage error or three not installed.
//
// three is looked up in $OBSCURANCE_THREE_DIR (a directory containing node_modules/three),
// defaulting to <repo>/target/viewer (scripts/setup installs it there, for the viewer too).
// Images are not decoded (node has no DOM): textures are stubbed, which is all the loader
// needs to build the scene graph and materials.

import { existsSync, readFileSync } from "node:fs";
import path from "node:path";
import { fileURLToPath, pathToFileURL } from "node:url";

const file = process.argv[2];
if (!file || process.argv.length > 3) {
  console.error("usage: node scripts/load-three.mjs FILE.glb");
  process.exit(2);
}
const repo = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "..");
const dir = path.resolve(process.env.OBSCURANCE_THREE_DIR || path.join(repo, "target", "viewer"));
const pkg = path.join(dir, "node_modules", "three");
if (!existsSync(path.join(pkg, "package.json"))) {
  console.error(`three is not installed in ${dir}; run scripts/setup`);
  process.exit(2);
}
const THREE = await import(pathToFileURL(path.join(pkg, "build", "three.module.js")).href);
const { GLTFLoader } = await import(pathToFileURL(path.join(pkg, "examples", "jsm", "loaders", "GLTFLoader.js")).href);

// No DOM in node: every image becomes an empty texture.
THREE.ImageBitmapLoader.prototype.load = function (url, onLoad) {
  const img = { width: 1, height: 1 };
  setTimeout(() => onLoad(img), 0);
  return img;
};
globalThis.createImageBitmap = globalThis.createImageBitmap || (async () => ({ width: 1, height: 1 }));
globalThis.self = globalThis.self || globalThis;
globalThis.URL.createObjectURL = globalThis.URL.createObjectURL || (() => "blob:stub");
globalThis.URL.revokeObjectURL = globalThis.URL.revokeObjectURL || (() => {});

const bytes = readFileSync(file);
const buf = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
const loader = new GLTFLoader();
loader.parse(
  buf,
  "",
  (gltf) => {
    const nodes = [];
    const meshes = [];
    const materials = new Map();
    gltf.scene.traverse((o) => {
      nodes.push(o.name);
      if (o.isMesh) {
        const mats = Array.isArray(o.material) ? o.material : [o.material];
        meshes.push({ name: o.name, vertexColors: !!o.geometry.attributes.color, materials: mats.map((m) => m.name) });
        for (const m of mats) {
          materials.set(m.uuid, { name: m.name, aoMap: !!m.aoMap, aoChannel: m.aoMap ? m.aoMap.channel : null, vertexColors: m.vertexColors });
        }
      }
    });
    console.log(
      JSON.stringify({
        scenes: gltf.scenes.length,
        objects: nodes.length,
        meshes,
        materials: [...materials.values()],
        animations: gltf.animations.map((a) => ({ name: a.name, tracks: a.tracks.length })),
        cameras: gltf.cameras.length,
      }),
    );
    process.exit(0);
  },
  (err) => {
    console.error(`${file}: GLTFLoader failed: ${err && err.message ? err.message : err}`);
    process.exit(1);
  },
);
