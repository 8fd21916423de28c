// npm run build: the player crate's bindings (web/crate) compiled to wasm32 with cargo, then
// wasm-bindgen (the CLI at the version of the wasm-bindgen crate, installed from crates.io
// into ../target/tools when missing) writes pkg/: flatskin_web.js and flatskin_web_bg.wasm.
import { execFileSync } from 'node:child_process';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const web = path.dirname(path.dirname(fileURLToPath(import.meta.url)));
const repo = path.dirname(web);
const crate = path.join(web, 'crate');
const version = fs.readFileSync(path.join(crate, 'Cargo.toml'), 'utf8').match(/wasm-bindgen = "=([0-9.]+)"/)[1];
const run = (cmd, args, opts = {}) => execFileSync(cmd, args, { stdio: 'inherit', ...opts });

run('cargo', ['build', '--release', '--target', 'wasm32-unknown-unknown', '--manifest-path', path.join(crate, 'Cargo.toml')], { cwd: web });

const tools = path.join(repo, 'target', 'tools');
const installed = path.join(tools, 'bin', 'wasm-bindgen');
const has = (bin) => {
  try {
    return execFileSync(bin, ['--version'], { encoding: 'utf8' }).trim().endsWith(version);
  } catch {
    return false;
  }
};
let bindgen = has('wasm-bindgen') ? 'wasm-bindgen' : installed;
if (!has(bindgen)) {
  console.log(`installing wasm-bindgen-cli ${version} into ${tools}`);
  run('cargo', ['install', 'wasm-bindgen-cli', '--version', version, '--root', tools]);
  bindgen = installed;
}
const wasm = path.join(crate, 'target', 'wasm32-unknown-unknown', 'release', 'flatskin_web.wasm');
run(bindgen, ['--target', 'web', '--out-dir', path.join(web, 'pkg'), '--no-typescript', wasm]);
const size = fs.statSync(path.join(web, 'pkg', 'flatskin_web_bg.wasm')).size;
console.log(`pkg/flatskin_web_bg.wasm: ${size} bytes`);
