#!/usr/bin/env node
// Checks a GLB with the Khronos glTF Validator and prints the report summary as JSON.
// Exit status 1 when the report has any error, 2 on usage or setup problems.
//
// Setup (once, outside the repository):
//   mkdir -p /tmp/gv && cd /tmp/gv && npm install gltf-validator
// Usage:
//   node tools/validate-gltf.mjs FILE.glb        (GLTF_VALIDATOR_DIR overrides /tmp/gv)
import { createRequire } from 'node:module';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';

const file = process.argv[2];
if (!file) {
  console.error('usage: node tools/validate-gltf.mjs FILE.glb');
  process.exit(2);
}
const dir = process.env.GLTF_VALIDATOR_DIR || '/tmp/gv';
let validator;
try {
  validator = createRequire(join(dir, 'node_modules', 'x.js'))('gltf-validator');
} catch (e) {
  console.error(`validate-gltf: cannot load gltf-validator from ${dir}: ${e.message}`);
  console.error('install it with: mkdir -p /tmp/gv && cd /tmp/gv && npm install gltf-validator');
  process.exit(2);
}
const bytes = new Uint8Array(readFileSync(file));
const report = await validator.validateBytes(bytes, { maxIssues: 100 });
const issues = report.issues;
const summary = {
  file,
  validatorVersion: report.validatorVersion,
  numErrors: issues.numErrors,
  numWarnings: issues.numWarnings,
  numInfos: issues.numInfos,
  numHints: issues.numHints,
  messages: issues.messages.map((m) => ({
    code: m.code,
    severity: ['error', 'warning', 'info', 'hint'][m.severity] ?? m.severity,
    pointer: m.pointer,
    message: m.message,
  })),
  info: report.info,
};
console.log(JSON.stringify(summary, null, 2));
process.exit(issues.numErrors > 0 ? 1 : 0);
