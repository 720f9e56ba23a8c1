"""The live viewer in a real browser: Debian's headless Chromium, driven by
Playwright (the DevTools protocol), against `sfcomp view` on loopback.

Called by scripts/viewer-test.sh, which builds everything first:

    python scripts/viewer-test.py --sfcomp target/debug/sfcomp --assets target/viewer \
        --blobs target/viewer/blobs --reference target/debug/examples/reference [--bench 10]

Checks, each failing the run on a mismatch:
1. actions: the page's module flies the golden blobs (every rule, exploit and
   explore, Pointmass2D and Pointer2D) for 300 steps with a fixed seed and
   task; every action equals the native core's (built without fused
   multiply-add) bit for bit: prints `viewer: N/N actions bit-exact`;
2. slider: moving a task-weight slider on the page changes the chosen heads
   and kappa exactly as the native core computes for the weights the page
   then flies;
3. damaged blobs: the file picker with a truncated and a corrupted blob shows
   the loader's own message, and the page goes on flying the blob it had;
   a task the rule cannot fly stops the robots with the core's message;
4. a screenshot of 64 robots on the mixture task: target/viewer/screenshot.png.
With --bench S: 64 robots with DAC-GPI for S seconds, the frame rate and the
page's own step time per frame.
"""

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

RULES = ["sfgpi", "msf", "sfcpi", "dac", "dacgpi"]
STEPS = 300
ROBOTS = 4


def fail(msg):
    print(f"FAIL: {msg}", flush=True)
    sys.exit(1)


def native(reference, *args):
    out = subprocess.run([str(reference), *map(str, args)], capture_output=True, text=True)
    if out.returncode != 0:
        fail(f"native reference {' '.join(map(str, args))}: {out.stderr.strip()}")
    return [json.loads(line) for line in out.stdout.splitlines()]


# The same sequence as viewer/examples/reference.rs, through the page's module.
RUN_JS = """
({rule, seed, robots, steps, task, explore}) => {
  const s = window.sfcomp;
  s.setRunning(false);
  const e = s.ui.engine;
  e.setRobots(robots);
  e.setRule(rule);
  e.setExplore(explore);
  if (task === "mixture") e.setMixture();
  else if (Array.isArray(task)) e.setWeights(Float32Array.from(task));
  else e.setWeights(Float32Array.from(e.info.presets[task]));
  e.reset(seed);
  const out = [];
  for (let t = 0; t < steps; t++) {
    e.step(1);
    out.push(Array.from(new Uint32Array(e.frame("action").buffer)));
  }
  return out;
}
"""

FRAME_JS = """
() => {
  const e = window.sfcomp.ui.engine;
  return {
    chosen: Array.from(e.frame("chosen")),
    kappa: Array.from(new Uint32Array(e.frame("kappa").buffer)),
    weights: Array.from(window.sfcomp.ui.weights),
  };
}
"""


def load_via_picker(page, path, env):
    page.set_input_files("#file", str(path))
    page.wait_for_function(f"document.getElementById('model-name').textContent.includes('{env}')")


def check_actions(page, blobs, reference):
    cases = [("pm2d", "pointmass2d", r, False) for r in RULES]
    cases += [("pm2d", "pointmass2d", "dacgpi", True), ("pm2d", "pointmass2d", "sfgpi", True)]
    cases += [("ptr2d", "pointer2d", r, False) for r in ("sfgpi", "dac", "dacgpi")]
    cases += [("ptr2d", "pointer2d", "msf", True)]
    total = same = 0
    for seed, (name, env, rule, explore) in enumerate(cases, start=11):
        blob = blobs / f"{name}.sfc"
        load_via_picker(page, blob, env)
        task = "mixture" if seed % 2 else "navigation"
        mode = "explore" if explore else "exploit"
        page_bits = page.evaluate(
            RUN_JS, {"rule": rule, "seed": seed, "robots": ROBOTS, "steps": STEPS, "task": task, "explore": explore}
        )
        ref = native(reference, blob, rule, seed, ROBOTS, STEPS, task, mode)
        if len(page_bits) != STEPS or len(ref) != STEPS:
            fail(f"{name} {rule} {mode}: {len(page_bits)} steps from the page, {len(ref)} from the native core")
        ok = 0
        for p_step, r_step in zip(page_bits, ref):
            a = len(r_step["action"]) // ROBOTS
            # One action per robot and step: all of its components, bit for bit.
            ok += sum(p_step[i * a : (i + 1) * a] == r_step["action"][i * a : (i + 1) * a] for i in range(ROBOTS))
        total += STEPS * ROBOTS
        same += ok
        print(f"  {env} {rule} {mode} ({task}, seed {seed}): {ok}/{STEPS * ROBOTS} actions bit-exact", flush=True)
    print(f"viewer: {same}/{total} actions bit-exact", flush=True)
    if same != total:
        fail("the page's actions differ from the native core's")


def check_slider(page, blobs, reference):
    load_via_picker(page, blobs / "pm2d.sfc", "pointmass2d")
    page.evaluate("() => window.sfcomp.setRunning(false)")
    page.fill("#robots", str(ROBOTS))
    page.dispatch_event("#robots", "change")
    page.select_option("#rule", "dacgpi")
    page.fill("#seed", "3")
    page.dispatch_event("#seed", "change")
    page.click("button[data-preset=navigation]")

    def one_step():
        page.click("#reset")
        page.click("#step")
        return page.evaluate(FRAME_JS)

    before = one_step()
    # The real slider: the first feature's weight (position error along x) to -20.
    page.fill("#w0", "-20")
    after = one_step()
    if after["weights"][0] != -20.0:
        fail(f"the slider did not set the weight: the page flies {after['weights']}")
    for label, got in (("before", before), ("after", after)):
        w = ",".join(repr(v) for v in got["weights"])
        ref = native(reference, blobs / "pm2d.sfc", "dacgpi", 3, ROBOTS, 1, f"weights {w}")[0]
        if got["chosen"] != ref["chosen"] or got["kappa"] != ref["kappa"]:
            fail(f"slider {label}: the page's chosen heads / kappa differ from the native core's")
    changed = before["chosen"] != after["chosen"] or before["kappa"] != after["kappa"]
    if not changed:
        fail("moving the slider changed neither the chosen heads nor kappa")
    print(
        f"viewer: slider p x 1 -> -20: chosen heads {before['chosen']} -> {after['chosen']}, "
        "kappa changed as the native core says",
        flush=True,
    )


def check_damaged(page, blobs, reference, out):
    load_via_picker(page, blobs / "pm2d.sfc", "pointmass2d")
    page.evaluate("() => window.sfcomp.setRunning(true)")
    good = (blobs / "pm2d.sfc").read_bytes()
    damaged = {
        "truncated": good[:1000],
        "bad-magic": b"XXXX" + good[4:],
    }
    for name, data in damaged.items():
        path = out / f"damaged-{name}.sfc"
        path.write_bytes(data)
        verdict = native(reference, "--check", path)[0]["verdict"]
        frames = page.evaluate("() => window.sfcomp.ui.engine.frame('steps')[0]")
        page.set_input_files("#file", str(path))
        page.wait_for_function("document.getElementById('error').style.display === 'block'")
        shown = page.inner_text("#error")
        if shown != verdict:
            fail(f"damaged blob {name}: the page shows {shown!r}, the loader says {verdict!r}")
        # Still flying the blob it had.
        page.wait_for_function(f"window.sfcomp.ui.engine.frame('steps')[0] !== {frames}")
        print(f"viewer: damaged blob ({name}) -> the page shows the loader's error: {shown}", flush=True)


def fly_64(page, blobs):
    """64 robots on the golden Pointmass2D blob, DAC-GPI, the mixture task, flying."""
    load_via_picker(page, blobs / "pm2d.sfc", "pointmass2d")
    page.fill("#robots", "64")
    page.dispatch_event("#robots", "change")
    page.select_option("#rule", "dacgpi")
    page.click("button[data-preset=mixture]")
    page.evaluate("() => window.sfcomp.setRunning(true)")


def check_step_refusal(page, blobs, reference):
    """MSF on an all-zero task cannot act: the page stops with the core's
    message (the native scene's, word for word); a valid task clears it."""
    load_via_picker(page, blobs / "pm2d.sfc", "pointmass2d")
    page.select_option("#rule", "msf")
    page.click("button[data-preset=velocity]")
    zero = page.evaluate("() => Array.from(window.sfcomp.ui.weights)")
    if any(zero):
        print(f"viewer: (step refusal not checked: this blob's velocity task is {zero})", flush=True)
        return
    page.click("#step")
    page.wait_for_function("document.getElementById('error').style.display === 'block'")
    shown = page.inner_text("#error")
    args = [reference, blobs / "pm2d.sfc", "msf", 0, ROBOTS, 1, "velocity"]
    out = subprocess.run([str(a) for a in args], capture_output=True, text=True)
    want = out.stderr.strip().removeprefix("error: ")
    if out.returncode == 0 or shown != want:
        fail(f"step refusal: the page shows {shown!r}, the native scene says {want!r}")
    page.click("button[data-preset=navigation]")
    page.wait_for_function("document.getElementById('error').style.display === 'none'")
    page.click("#step")
    if page.is_visible("#error"):
        fail(f"after a valid task the page still refuses: {page.inner_text('#error')}")
    print(f"viewer: a task MSF cannot fly stops the robots with the core's message: {shown}", flush=True)


def screenshot(page, blobs, out):
    fly_64(page, blobs)
    page.wait_for_timeout(4000)
    page.evaluate("() => { window.sfcomp.ui.selected = 5; }")
    page.wait_for_timeout(200)
    path = out / "screenshot.png"
    page.screenshot(path=str(path))
    print(f"viewer: screenshot {path}", flush=True)


def bench(page, blobs, seconds):
    fly_64(page, blobs)
    page.wait_for_timeout(1000)
    rates, steps, draws = [], [], []
    t_end = time.time() + seconds
    while time.time() < t_end:
        page.wait_for_timeout(2000)
        s = page.evaluate("() => window.sfcomp.stats()")
        rates.append(s["fps"])
        steps += s["stepMs"]
        draws += s["drawMs"]
    steps.sort()
    p90 = steps[int(0.9 * (len(steps) - 1))]
    print(
        f"viewer bench: 64 robots, dacgpi, mixture: {statistics.median(rates):.1f} frames/s "
        f"(median of {len(rates)} 2-s windows, min {min(rates):.1f}); step per frame median "
        f"{statistics.median(steps):.2f} ms, p90 {p90:.2f} ms, max {steps[-1]:.2f} ms ({len(steps)} frames); "
        f"drawing per frame median {statistics.median(draws):.2f} ms",
        flush=True,
    )


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sfcomp", type=Path, required=True)
    p.add_argument("--assets", type=Path, required=True)
    p.add_argument("--blobs", type=Path, required=True)
    p.add_argument("--reference", type=Path, required=True)
    p.add_argument("--chromium", default="/usr/bin/chromium")
    p.add_argument("--bench", type=float, default=0.0, help="seconds of the frame-rate benchmark (0: none)")
    args = p.parse_args()
    server = subprocess.Popen(
        [str(args.sfcomp), "view", "--model", str(args.blobs / "pm2d.sfc"), "--port", "0", "--assets", str(args.assets)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        line = server.stdout.readline()
        if not line.startswith("viewer: http://"):
            fail(f"sfcomp view printed {line!r}")
        url = line.split()[1]
        with sync_playwright() as pw:
            # --no-sandbox: CI runs as root, where Chromium's sandbox refuses to start.
            browser = pw.chromium.launch(executable_path=args.chromium, headless=True, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1140, "height": 820})
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            page.wait_for_function("window.sfcomp && window.sfcomp.ui.engine && window.sfcomp.ui.engine.info")
            if args.bench:
                bench(page, args.blobs, args.bench)
            else:
                check_actions(page, args.blobs, args.reference)
                check_slider(page, args.blobs, args.reference)
                check_damaged(page, args.blobs, args.reference, args.assets)
                check_step_refusal(page, args.blobs, args.reference)
                screenshot(page, args.blobs, args.assets)
            if errors:
                fail(f"the page raised: {errors}")
            browser.close()
    finally:
        server.terminate()
        server.wait(timeout=10)


if __name__ == "__main__":
    main()
