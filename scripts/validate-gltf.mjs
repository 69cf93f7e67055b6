#!/usr/bin/env node
// Validate a glTF/GLB file with the Khronos glTF validator and print its report as JSON.
//
// Usage: node scripts/validate-gltf.mjs FILE.glb
// Exit status: 0 = no errors (warnings, infos and hints are allowed and printed),
//              1 = the validator reported errors, 2 = usage error or validator not installed.
//
// The validator package is looked up in $OBSCURANCE_GLTF_VALIDATOR_DIR (a directory containing
// node_modules/gltf-validator), defaulting to <repo>/target/gltf-validator. Install it with:
//
//   npm install --prefix target/gltf-validator gltf-validator@2.0.0-dev.3.10

import { createRequire } from "node:module";
import { existsSync, readFileSync } from "node:fs";
import path from "node:path";
import { fileURLToPath } from "node:url";

const file = process.argv[2];
if (!file || process.argv.length > 3) {
  console.error("usage: node scripts/validate-gltf.mjs FILE.glb");
  process.exit(2);
}

const repo = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "..");
const dir = path.resolve(process.env.OBSCURANCE_GLTF_VALIDATOR_DIR || path.join(repo, "target", "gltf-validator"));
const pkg = path.join(dir, "node_modules", "gltf-validator");
if (!existsSync(path.join(pkg, "package.json"))) {
  console.error(`gltf-validator is not installed in ${dir}`);
  console.error("install: npm install --prefix target/gltf-validator gltf-validator@2.0.0-dev.3.10");
  process.exit(2);
}
const validator = createRequire(path.join(dir, "package.json"))(pkg);

let bytes;
try {
  bytes = new Uint8Array(readFileSync(file));
} catch (e) {
  console.error(`${file}: ${e.message}`);
  process.exit(2);
}

let report;
try {
  report = await validator.validateBytes(bytes, {
    uri: path.basename(file),
    maxIssues: 0, // report every issue
    writeTimestamp: false,
    // A GLB written by obscurance is self-contained; any external URI is itself a finding.
    externalResourceFunction: (uri) => Promise.reject(new Error(`external resource ${uri} not allowed`)),
  });
} catch (e) {
  console.error(`${file}: the validator could not read the file: ${e}`);
  process.exit(1);
}

console.log(JSON.stringify(report, null, 2));
const { numErrors, numWarnings, numInfos, numHints } = report.issues;
console.error(
  `${file}: ${numErrors} error(s), ${numWarnings} warning(s), ${numInfos} info(s), ${numHints} hint(s) ` +
    `(gltf-validator ${validator.version()})`,
);
process.exit(numErrors > 0 ? 1 : 0);
