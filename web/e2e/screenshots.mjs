// Refreshes docs/screenshots/ (not run by CI): starts `fauna serve` on a
// fresh database with a `fauna synth` dataset, walks through the UI and
// saves a 1280×800 picture of each view.
//   node web/e2e/screenshots.mjs [path/to/fauna]   (default target/release/fauna)

import { execFileSync, spawn } from 'node:child_process';
import { mkdirSync, mkdtempSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { dirname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { walkthrough } from './walkthrough.mjs';

const repo = resolve(dirname(fileURLToPath(import.meta.url)), '../..');
const fauna = resolve(process.argv[2] || join(repo, 'target/release/fauna'));
const out = join(repo, 'docs/screenshots');
const work = mkdtempSync(join(tmpdir(), 'fauna-screenshots-'));
mkdirSync(out, { recursive: true });
execFileSync(fauna, ['synth', '--out', join(work, 'synth'), '--images', '2'], { stdio: 'ignore' });
const server = spawn(fauna, ['serve', '--addr', '127.0.0.1:0', '--db', join(work, 'fauna.db'), '--data-dir', join(work, 'data')], { stdio: ['ignore', 'pipe', 'ignore'] });
try {
  const url = await new Promise((done, fail) => {
    server.stdout.on('data', (chunk) => {
      const found = String(chunk).match(/listening on (http:\/\/\S+)/);
      if (found) done(found[1]);
    });
    server.on('exit', (code) => fail(new Error(`fauna serve exited with ${code}`)));
  });
  const errors = await walkthrough(url, join(work, 'synth'), {
    shot: async (page, name) => {
      // The side column from its top, wherever the flow left it.
      await page.evaluate(() => document.querySelector('#view .side')?.scrollTo(0, 0));
      await page.screenshot({ path: join(out, `${name}.png`) });
      console.log(`docs/screenshots/${name}.png`);
    },
  });
  if (errors) process.exitCode = 1;
} finally {
  server.kill();
  rmSync(work, { recursive: true, force: true });
}
