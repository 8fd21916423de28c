// npm run build: the player's C ABI (the crate flatskin-capi, ../capi) compiled to wasm32 with
// cargo, copied to pkg/flatskin.wasm. src/wasm.js is its JavaScript binding, written by hand:
// nothing else is generated, and no tool beyond cargo and the wasm32 target is installed.
import { execFileSync } from 'node:child_process';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const web = path.dirname(path.dirname(fileURLToPath(import.meta.url)));
const repo = path.dirname(web);
const run = (cmd, args) => execFileSync(cmd, args, { stdio: 'inherit', cwd: repo });

try {
  run('rustup', ['target', 'add', 'wasm32-unknown-unknown']);
} catch {
  console.log('rustup is not here: the wasm32-unknown-unknown target must be installed');
}
// Single threaded (no rayon in wasm32).
run('cargo', ['build', '--release', '--target', 'wasm32-unknown-unknown', '-p', 'flatskin-capi', '--no-default-features']);
const target = process.env.CARGO_TARGET_DIR ?? path.join(repo, 'target');
const built = path.join(target, 'wasm32-unknown-unknown', 'release', 'flatskin_capi.wasm');
fs.mkdirSync(path.join(web, 'pkg'), { recursive: true });
const out = path.join(web, 'pkg', 'flatskin.wasm');
fs.copyFileSync(built, out);
console.log(`pkg/flatskin.wasm: ${fs.statSync(out).size} bytes`);
