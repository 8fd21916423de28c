// Headless Chromium (Debian's, at /usr/bin/chromium or FLATSKIN_CHROMIUM) driven by
// playwright-core, with WebGL2 from SwiftShader (no GPU needed).
import { chromium } from 'playwright-core';
import fs from 'node:fs';

export function chromiumPath() {
  const candidates = [process.env.FLATSKIN_CHROMIUM, '/usr/bin/chromium', '/usr/bin/chromium-browser'].filter(Boolean);
  const found = candidates.find((p) => fs.existsSync(p));
  if (!found) throw new Error(`no Chromium found (tried ${candidates.join(', ')}; apt-get install chromium)`);
  return found;
}

export function launch() {
  return chromium.launch({
    executablePath: chromiumPath(),
    headless: true,
    args: [
      '--no-sandbox',
      '--use-angle=swiftshader',
      '--enable-unsafe-swiftshader',
      '--ignore-gpu-blocklist',
      '--disable-quic',
      '--no-first-run',
      '--disable-background-networking',
      '--disable-component-update',
      '--disable-sync',
    ],
  });
}
