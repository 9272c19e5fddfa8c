// Validate glTF/GLB files with Khronos' glTF-Validator (npm package gltf-validator).
//   node tools/gltf_validate.mjs FILE.glb [...]   -> one JSON line per file:
//   {"file", "errors", "warnings", "infos", "hints", "messages": [first 20 error/warning messages]}
// Exit code 0 when every file has 0 errors, 1 otherwise.
import { readFile } from 'node:fs/promises';
import { createRequire } from 'node:module';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
const require = createRequire(path.join(here, '..', 'package.json'));
const validator = require('gltf-validator');

let failed = false;
for (const file of process.argv.slice(2)) {
  const data = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(data, {
    uri: path.basename(file),
    maxIssues: 200,
    externalResourceFunction: (uri) =>
      readFile(path.resolve(path.dirname(file), decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
  });
  const issues = report.issues;
  const messages = issues.messages
    .filter((m) => m.severity <= 1)
    .slice(0, 20)
    .map((m) => `${m.severity === 0 ? 'E' : 'W'} ${m.code} ${m.pointer || ''}: ${m.message}`);
  console.log(JSON.stringify({
    file, errors: issues.numErrors, warnings: issues.numWarnings,
    infos: issues.numInfos, hints: issues.numHints, messages,
  }));
  if (issues.numErrors > 0) failed = true;
}
process.exit(failed ? 1 : 0);
