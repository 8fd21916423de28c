// Validates a .glb or .gltf with the Khronos glTF validator (npm gltf-validator) and prints
// its report's counts and messages as one JSON line; exits 1 when the report has errors.
// Usage: node web/scripts/validate-gltf.mjs FILE
import { readFile } from 'node:fs/promises';
import validator from 'gltf-validator';

const file = process.argv[2];
if (!file) {
  console.error('usage: validate-gltf.mjs FILE.glb|FILE.gltf');
  process.exit(2);
}
const bytes = new Uint8Array(await readFile(file));
const report = await validator.validateBytes(bytes, {
  uri: file,
  maxIssues: 100,
  externalResourceFunction: () => Promise.reject(new Error('external resources are not used')),
});
const { numErrors, numWarnings, numInfos, numHints, messages } = report.issues;
console.log(JSON.stringify({
  numErrors, numWarnings, numInfos, numHints,
  messages: messages.map((m) => ({ code: m.code, severity: m.severity, pointer: m.pointer, message: m.message })),
  info: report.info,
}));
process.exit(numErrors > 0 ? 1 : 0);
