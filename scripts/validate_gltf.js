// Khronos glTF validator on a .glb: prints the issue counts, exits 1 on any error.
// usage: NODE_PATH=.ci/node/node_modules node scripts/validate_gltf.js FILE.glb
const fs = require("fs");
const validator = require("gltf-validator");
const path = process.argv[2];
const data = new Uint8Array(fs.readFileSync(path));
validator.validateBytes(data, { maxIssues: 50 }).then((report) => {
  const i = report.issues;
  console.log(`gltf-validator ${report.validatorVersion}: ${path}: ${i.numErrors} errors, ` +
              `${i.numWarnings} warnings, ${i.numInfos} infos, ${i.numHints} hints`);
  for (const m of i.messages.slice(0, 10)) console.log(`  ${m.severity} ${m.code}: ${m.message} (${m.pointer || ""})`);
  process.exit(i.numErrors > 0 ? 1 : 0);
}).catch((e) => { console.error("validation failed:", e); process.exit(2); });
