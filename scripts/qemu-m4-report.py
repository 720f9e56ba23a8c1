#!/usr/bin/env python3
"""Report of scripts/qemu-m4.sh (standard library only).

  qemu-m4-report.py report ELF FIRMWARE_OUT COUNTS HOST_OUT
      instructions per control step, boot cost (both slots validated), section
      sizes and margins on the board, peak stack, and the comparison of the
      actions computed in QEMU with the host core's; exits 1 on any mismatch or
      missing measurement. FIRMWARE_OUT, COUNTS and HOST_OUT may hold several
      runs one after the other (one per model flown).
  qemu-m4-report.py corrupt SLOT_IMAGE KIND OUT
      writes a damaged copy of a slot image (`sfcomp export --format bin`):
      KIND payload = one flipped bit in the blob's tensor data, header = one
      flipped bit of the slot header's generation.
  qemu-m4-report.py erased LEN OUT
      writes LEN bytes of erased flash (0xff).
"""
import struct
import sys

RULES = [("sfgpi", "SF-GPI"), ("msf", "MSF"), ("dac", "DAC"), ("dacgpi", "DAC-GPI")]
SHAPES = [("pm2d", "Pointmass2D"), ("ptr2d", "Pointer2D")]
TOL = 1e-6
CLOCK_HZ = 168e6
CPI = (1.0, 1.5, 2.0)  # 1.5 is the central assumption (docs/embedded.md)


def sections(elf_path):
    """{name: (addr, file offset, size, type)} of an ELF32 little-endian file."""
    data = open(elf_path, "rb").read()
    if data[:4] != b"\x7fELF" or data[4] != 1 or data[5] != 1:
        sys.exit(f"{elf_path}: not a little-endian ELF32 file")
    shoff, = struct.unpack_from("<I", data, 0x20)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x2E)
    hdrs = [struct.unpack_from("<IIIIIIIIII", data, shoff + i * shentsize) for i in range(shnum)]
    strtab = hdrs[shstrndx]
    names = data[strtab[4]: strtab[4] + strtab[5]]
    out = {}
    for h in hdrs:
        name = names[h[0]: names.index(b"\0", h[0])].decode()
        out[name] = (h[3], h[4], h[5], h[1])
    return out, data


def f32(hexbits):
    return struct.unpack("<f", int(hexbits, 16).to_bytes(4, "little"))[0]


def records(path, tag):
    return [line.split() for line in open(path) if line.startswith(tag + " ")]


def fail(msg):
    print(f"FAIL: {msg}")
    sys.exit(1)


def report(elf, fw_out, counts_path, host_out):
    labels = [" ".join(r[1:]) for r in records(fw_out, "M")]
    counts, plugin_errors = [], []
    for line in open(counts_path):
        if line.startswith("error"):
            plugin_errors.append(line.strip())
        elif line[:1].isdigit():
            counts.append(int(line))
    if plugin_errors:
        fail("instruction counter: " + "; ".join(plugin_errors))
    if len(counts) != len(labels):
        fail(f"{len(labels)} measured regions printed but {len(counts)} counted")
    if not labels or labels[0] != "calib":
        fail("no calibration region")
    regions = dict(zip(labels, counts))
    overhead = regions["calib"]

    steps = {}
    for label, n in zip(labels, counts):
        kind, *rest = label.split()
        if kind == "step":
            steps.setdefault((rest[0], rest[1]), []).append(n - overhead)

    print(f"instructions per control step (one on-board Controller::tick, exploit mode), counted by the")
    print(f"QEMU TCG plugin between the marker functions, marker overhead ({overhead}) subtracted;")
    print(f"time and rate on a 168 MHz Cortex-M4F at CPI {CPI[1]} (CPI {CPI[0]} .. {CPI[2]} in brackets)")
    print(f"  {'shape':<12} {'rule':<8} {'steps':>5} {'min':>9} {'mean':>11} {'max':>9}   {'ms/step':>7}  {'Hz':>8}  {'Hz range':>15}")
    for shape, shape_name in SHAPES:
        for rule, rule_name in RULES:
            xs = steps.get((shape, rule))
            if not xs:
                fail(f"no control step measured for {shape_name} {rule_name}")
            mean = sum(xs) / len(xs)
            ms = mean * CPI[1] / CLOCK_HZ * 1e3
            hz = [CLOCK_HZ / (mean * c) for c in CPI]
            print(f"  {shape_name:<12} {rule_name:<8} {len(xs):>5} {min(xs):>9} {mean:>11.1f} {max(xs):>9}"
                  f"   {ms:>7.2f}  {hz[1]:>8.1f}  {hz[2]:>6.1f} .. {hz[0]:.1f}")
    boots = [n - overhead for label, n in zip(labels, counts) if label == "boot"]
    flown = [r[2].rstrip(":") for r in records(fw_out, "I") if r[1] == "blob"]
    if len(boots) != len(flown) or not boots:
        fail(f"{len(boots)} boots measured, {len(flown)} models flown")
    for n, shape in zip(boots, flown):
        name = dict(SHAPES).get(shape, shape)
        print(f"  boot, both slots validated and one chosen (flying {name}): {n} instructions")

    secs, _ = sections(elf)
    print("image sections (bytes; the models are in the flash slots, not in the image):")
    for name in (".vector_table", ".text", ".rodata", ".data", ".bss"):
        size = secs[name][2] if name in secs else 0
        print(f"  {name:<14} {size:>8}")
    flash = sum(secs[n][2] for n in (".vector_table", ".text", ".rodata", ".data") if n in secs)
    ram = sum(secs[n][2] for n in (".data", ".bss", ".uninit") if n in secs)
    board = next((r for r in records(fw_out, "I") if r[1] == "board"), None)
    if board is None:
        fail("the firmware did not name its board")
    # I board NAME: firmware region START LEN bytes, RAM START LEN bytes
    region, ram_len = int(board[6]), int(board[10])
    print(f"  flash {flash} bytes of the {region}-byte firmware region of {board[2].rstrip(':')}"
          f" ({region - flash} free, {100 * (region - flash) / region:.0f} %), static RAM {ram} bytes")

    print("peak stack use (painted RAM, deepest word written, from the top of the stack):")
    stack = {(r[1], r[2]): int(r[3]) for r in records(fw_out, "S")}
    for shape, shape_name in SHAPES:
        cells = []
        for rule, rule_name in RULES:
            if (shape, rule) not in stack:
                fail(f"no stack measurement for {shape_name} {rule_name}")
            cells.append(f"{rule_name} {stack[(shape, rule)]}")
        print(f"  {shape_name:<12} " + ", ".join(cells))
    peak = max(stack.values())
    print(f"  peak over all: {peak} bytes; with the static RAM {ram + peak} of the board's {ram_len} bytes of RAM"
          f" ({ram_len - ram - peak} free, {100 * (ram_len - ram - peak) / ram_len:.0f} %)")

    fw = records(fw_out, "R")
    host = records(host_out, "R")
    if len(fw) != len(host) or not fw:
        fail(f"QEMU printed {len(fw)} control steps, the host {len(host)}")
    exact_act = exact_obs = 0
    worst = 0.0
    for a, b in zip(fw, host):
        if a[1:4] != b[1:4]:
            fail(f"step order differs: QEMU {' '.join(a[1:4])} vs host {' '.join(b[1:4])}")
        ia, ib = a.index("act"), b.index("act")
        obs_a, obs_b = a[a.index("obs") + 1: ia], b[b.index("obs") + 1: ib]
        act_a, act_b = a[ia + 1:], b[ib + 1:]
        exact_obs += obs_a == obs_b
        exact_act += act_a == act_b
        if len(act_a) != len(act_b):
            fail(f"{' '.join(a[1:4])}: action lengths differ")
        for x, y in zip(act_a, act_b):
            d = abs(f32(x) - f32(y))
            if not d <= TOL:
                fail(f"{' '.join(a[1:4])}: action QEMU {f32(x)!r} vs host {f32(y)!r} (|diff| {d:g} > {TOL:g})")
            worst = max(worst, d)
    print(f"agreement with the host build of sfcomp-core (same blobs, same seeds, closed loop):")
    print(f"  {len(fw)} control steps: {exact_act} actions and {exact_obs} observations bit-for-bit equal;"
          f" max |action diff| {worst:g} (tolerance {TOL:g})")
    # The host reference (firmware-sim's build of the core: no std, unfused
    # multiply-adds like the M4) must agree to the bit, not just within TOL.
    if exact_act != len(fw) or exact_obs != len(fw):
        fail(f"only {exact_act} of {len(fw)} actions and {exact_obs} observations are bit-for-bit equal")


def corrupt(image_path, kind, out):
    bad = bytearray(open(image_path, "rb").read())
    if bad[:4] != b"SFSL":
        sys.exit(f"{image_path} is not a slot image")
    if kind == "payload":
        bad[len(bad) - 7] ^= 0x40
    elif kind == "header":
        bad[8] ^= 0x01
    else:
        sys.exit(f"unknown corruption {kind}")
    open(out, "wb").write(bad)


def erased(length, out):
    open(out, "wb").write(b"\xff" * int(length))


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] == "report":
        report(*sys.argv[2:])
    elif len(sys.argv) == 5 and sys.argv[1] == "corrupt":
        corrupt(*sys.argv[2:])
    elif len(sys.argv) == 4 and sys.argv[1] == "erased":
        erased(*sys.argv[2:])
    else:
        sys.exit(__doc__)
