// Validate a .gltf/.glb with the Khronos glTF validator (npm package gltf-validator) and print
// its JSON report. Exit 3 when the package is not installed (tests then skip unless CI requires it).
// UNUSED_OBJECT infos are left out unless the second argument is --unused.
import fs from 'node:fs';
import path from 'node:path';
import { createRequire } from 'node:module';

const require = createRequire(import.meta.url);
let validator;
try {
  validator = require('gltf-validator');
} catch {
  process.exit(3);
}
const file = process.argv[2];
const data = new Uint8Array(fs.readFileSync(file));
const dir = path.dirname(file);
const report = await validator.validateBytes(data, {
  uri: path.basename(file),
  maxIssues: 100,
  ignoredIssues: process.argv[3] === '--unused' ? [] : ['UNUSED_OBJECT'],
  externalResourceFunction: (uri) =>
    new Promise((resolve, reject) => {
      const p = path.resolve(dir, decodeURIComponent(uri));
      fs.readFile(p, (err, d) => (err ? reject(err.toString()) : resolve(new Uint8Array(d))));
    }),
});
console.log(JSON.stringify(report));
