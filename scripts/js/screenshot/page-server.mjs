// What the headless three.js checks share (screenshot.mjs, vat-three.mjs, ../web-check.mjs):
// - servePage(page, files): an HTTP server on 127.0.0.1 at a free port serving the HTML `page`
//   at `/`, `files` ({'/name': {body, type}}) at their paths, and three.js from
//   scripts/js/node_modules/three under /three/ (nothing outside that folder); 404 otherwise.
//   Returns {server, port}.
// - launchChromium(): Debian's chromium (or $CHROMIUM) through playwright-core, WebGL on
//   SwiftShader.
import http from 'node:http';
import { readFile } from 'node:fs/promises';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = path.dirname(fileURLToPath(import.meta.url));
const threeDir = path.resolve(here, '../node_modules/three');

export async function servePage(page, files = {}) {
  const server = http.createServer(async (req, res) => {
    const url = new URL(req.url, 'http://localhost');
    try {
      if (url.pathname === '/') {
        res.writeHead(200, { 'content-type': 'text/html' });
        res.end(page);
      } else if (Object.hasOwn(files, url.pathname)) {
        const f = files[url.pathname];
        res.writeHead(200, { 'content-type': f.type || 'application/octet-stream' });
        res.end(f.body);
      } else if (url.pathname.startsWith('/three/')) {
        const p = path.resolve(threeDir, '.' + url.pathname.slice('/three'.length));
        if (!p.startsWith(threeDir + path.sep)) throw new Error('outside three');
        const body = await readFile(p);
        res.writeHead(200, { 'content-type': p.endsWith('.js') ? 'text/javascript' : 'application/octet-stream' });
        res.end(body);
      } else if (url.pathname === '/favicon.ico') {
        res.writeHead(204);
        res.end();
      } else {
        res.writeHead(404);
        res.end();
      }
    } catch {
      res.writeHead(404);
      res.end();
    }
  });
  await new Promise((r) => server.listen(0, '127.0.0.1', r));
  return { server, port: server.address().port };
}

export function launchChromium() {
  return chromium.launch({
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    args: ['--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist'],
  });
}
