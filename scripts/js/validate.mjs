// Validates GLB/glTF files with the Khronos glTF-Validator.
// Usage: node validate.mjs FILE... ; prints one JSON summary line per file and exits 1 when any
// file has an error or a warning (infos and hints are printed but allowed).
import { readFile } from 'node:fs/promises';
import validator from 'gltf-validator';

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error('usage: node validate.mjs FILE...');
  process.exit(2);
}
let bad = 0;
for (const file of files) {
  const data = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(data, { uri: file, maxIssues: 0, writeTimestamp: false });
  const { numErrors, numWarnings, numInfos, numHints, messages } = report.issues;
  for (const m of messages) {
    const sev = ['error', 'warning', 'info', 'hint'][m.severity] ?? String(m.severity);
    console.error(`${file}: ${sev} ${m.code} at ${m.pointer ?? m.offset ?? '?'}: ${m.message}`);
  }
  console.log(JSON.stringify({ file, validator: report.validatorVersion, errors: numErrors, warnings: numWarnings, infos: numInfos, hints: numHints }));
  if (numErrors > 0 || numWarnings > 0) bad += 1;
}
process.exit(bad > 0 ? 1 : 0);
