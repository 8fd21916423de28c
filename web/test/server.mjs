// A static server on 127.0.0.1 for the browser tests and benches: web/ at /, a folder of test
// files at /files/, HTTP Range requests, and throttling (`?throttle=BYTES_PER_SECOND` on a
// file's URL). It logs every /files/ request (path, range, status, bytes sent).
import fs from 'node:fs';
import http from 'node:http';
import path from 'node:path';

const TYPES = {
  '.html': 'text/html; charset=utf-8',
  '.js': 'text/javascript; charset=utf-8',
  '.mjs': 'text/javascript; charset=utf-8',
  '.json': 'application/json',
  '.wasm': 'application/wasm',
  '.fsk': 'application/octet-stream',
};

export function serve({ root, files, ranges = true }) {
  const log = [];
  const server = http.createServer((req, res) => {
    const url = new URL(req.url, 'http://x');
    const inFiles = url.pathname.startsWith('/files/');
    const base = inFiles ? files : root;
    const rel = decodeURIComponent(inFiles ? url.pathname.slice('/files/'.length) : url.pathname.slice(1));
    const file = path.resolve(base, rel || 'index.html');
    if (!file.startsWith(path.resolve(base)) || !fs.existsSync(file) || !fs.statSync(file).isFile()) {
      res.writeHead(404).end('not found');
      return;
    }
    const size = fs.statSync(file).size;
    let start = 0, end = size - 1, status = 200;
    const range = req.headers.range;
    if (range && ranges && inFiles) {
      const m = /^bytes=(\d*)-(\d*)$/.exec(range);
      if (!m) {
        res.writeHead(416).end();
        return;
      }
      if (m[1] === '') start = Math.max(0, size - Number(m[2]));
      else {
        start = Number(m[1]);
        if (m[2] !== '') end = Math.min(Number(m[2]), size - 1);
      }
      status = 206;
    }
    const headers = {
      'content-type': TYPES[path.extname(file)] ?? 'application/octet-stream',
      'content-length': end - start + 1,
      'cache-control': 'no-store',
    };
    if (ranges && inFiles) headers['accept-ranges'] = 'bytes';
    if (status === 206) headers['content-range'] = `bytes ${start}-${end}/${size}`;
    res.writeHead(status, headers);
    const entry = { path: url.pathname, range: range ?? null, status, sent: 0, done: false };
    if (inFiles) log.push(entry);
    const body = fs.readFileSync(file).subarray(start, end + 1);
    const rate = Number(url.searchParams.get('throttle') ?? 0);
    if (!rate || status === 206) {
      entry.sent = body.length;
      entry.done = true;
      res.end(body);
      return;
    }
    // Throttled: a twentieth of the rate every 50 ms.
    const step = Math.max(1, Math.floor(rate / 20));
    let at = 0;
    const timer = setInterval(() => {
      if (res.destroyed) return clearInterval(timer);
      const piece = body.subarray(at, at + step);
      at += piece.length;
      entry.sent = at;
      if (at >= body.length) {
        clearInterval(timer);
        entry.done = true;
        res.end(piece);
      } else res.write(piece);
    }, 50);
  });
  return new Promise((resolve) =>
    server.listen(0, '127.0.0.1', () =>
      resolve({
        url: `http://127.0.0.1:${server.address().port}`,
        log,
        close: () => new Promise((r) => { server.closeAllConnections?.(); server.close(r); }),
      }),
    ),
  );
}
