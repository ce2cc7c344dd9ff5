// Run the Khronos glTF-Validator (npm package gltf-validator) on .glb / .gltf files and print one
// JSON report per file, as a JSON array on stdout.
//
//     GLTF_VALIDATOR_MODULES=DIR node scripts/gltf_validate.mjs FILE...
//
// DIR is the npm --prefix the package was installed into (DIR/node_modules/gltf-validator);
// tests/conftest.py installs it there once (README: the glTF-Validator in the tests).
// Exit code 0 when every file was validated (whatever its issues), 2 on a usage or load error.
import { createRequire } from "node:module";
import { readFile } from "node:fs/promises";
import path from "node:path";

const prefix = process.env.GLTF_VALIDATOR_MODULES;
const files = process.argv.slice(2);
if (!prefix || files.length === 0) {
  console.error("usage: GLTF_VALIDATOR_MODULES=DIR node gltf_validate.mjs FILE...");
  process.exit(2);
}
const require = createRequire(path.join(path.resolve(prefix), "node_modules", "noop.js"));
const validator = require("gltf-validator");

const reports = [];
for (const file of files) {
  const data = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(data, {
    uri: path.basename(file),
    maxIssues: 0, // all of them
    externalResourceFunction: (uri) =>
      readFile(path.resolve(path.dirname(file), decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
  });
  reports.push(report);
}
process.stdout.write(JSON.stringify(reports) + "\n");
