// The e2e test (run by tests/web.rs): node run.mjs URL SYNTH_DIR [TOKEN]
import { walkthrough } from './walkthrough.mjs';

const [url, synthDir, token] = process.argv.slice(2);
try {
  const errors = await walkthrough(url.replace(/\/$/, ''), synthDir, { token });
  if (errors) {
    console.error(`${errors} console errors`);
    process.exit(1);
  }
  console.log('web e2e: ok');
} catch (e) {
  console.error(e);
  process.exit(1);
}
