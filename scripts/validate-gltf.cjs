// The Khronos glTF validator (npm gltf-validator) over each file given: prints one JSON line
// per file ({file, errors, warnings, messages}) and exits 1 when any file has an error.
const fs = require("fs");
const path = require("path");
const validator = require("gltf-validator");

async function main(files) {
  let failed = false;
  for (const file of files) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
      uri: path.basename(file),
      maxIssues: 50,
    });
    const issues = report.issues;
    console.log(JSON.stringify({
      file,
      errors: issues.numErrors,
      warnings: issues.numWarnings,
      messages: issues.messages.map((m) => `${m.severity} ${m.code} ${m.pointer || ""} ${m.message}`),
    }));
    failed = failed || issues.numErrors > 0;
  }
  process.exit(failed ? 1 : 0);
}

if (process.argv.length < 3) {
  console.error("usage: node scripts/validate-gltf.cjs FILE.glb [FILE.glb ...]");
  process.exit(2);
}
main(process.argv.slice(2)).catch((e) => {
  console.error(String(e));
  process.exit(2);
});
