#!/usr/bin/env python3
"""Report of scripts/qemu-m4.sh (standard library only).

  qemu-m4-report.py report ELF FIRMWARE_OUT COUNTS HOST_OUT
      instructions per control step, blob validation cost, section sizes, peak
      stack, and the comparison of the actions computed in QEMU with the host
      core's; exits 1 on any mismatch or missing measurement.
  qemu-m4-report.py corrupt ELF BLOB KIND OUT_ELF OUT_BLOB
      writes a copy of the image whose embedded BLOB is damaged (KIND: payload
      = one flipped bit in the tensor data, magic = first byte changed), and the
      damaged blob itself for the host to compute the loader's error from.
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
    for shape, shape_name in SHAPES:
        n = regions.get(f"load {shape}")
        if n is None:
            fail(f"blob validation of {shape_name} not measured")
        print(f"  blob validation, CompositionModel::from_bytes ({shape_name}): {n - overhead} instructions")

    secs, _ = sections(elf)
    blob_bytes = sum(int(r[3]) for r in records(fw_out, "I") if r[1] == "blob")
    print("image sections (bytes):")
    for name in (".vector_table", ".text", ".rodata", ".data", ".bss"):
        size = secs[name][2] if name in secs else 0
        extra = f"  (embedded blobs: {blob_bytes}; code constants: {size - blob_bytes})" if name == ".rodata" else ""
        print(f"  {name:<14} {size:>8}{extra}")
    flash = sum(secs[n][2] for n in (".vector_table", ".text", ".rodata", ".data") if n in secs)
    ram = sum(secs[n][2] for n in (".data", ".bss", ".uninit") if n in secs)
    print(f"  flash {flash} bytes ({flash - blob_bytes} without the blobs), static RAM {ram} bytes")

    print("peak stack use (painted RAM, deepest word written, from the top of the stack):")
    stack = {(r[1], r[2]): int(r[3]) for r in records(fw_out, "S")}
    for shape, shape_name in SHAPES:
        cells = []
        for rule, rule_name in RULES:
            if (shape, rule) not in stack:
                fail(f"no stack measurement for {shape_name} {rule_name}")
            cells.append(f"{rule_name} {stack[(shape, rule)]}")
        print(f"  {shape_name:<12} " + ", ".join(cells))
    print(f"  peak over all: {max(stack.values())} bytes")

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


def corrupt(elf, blob_path, kind, out_elf, out_blob):
    data = bytearray(open(elf, "rb").read())
    blob = open(blob_path, "rb").read()
    at = data.find(blob)
    if at < 0 or data.find(blob, at + 1) >= 0:
        sys.exit(f"{blob_path} is not embedded exactly once in {elf}")
    bad = bytearray(blob)
    if kind == "payload":
        bad[len(bad) - 7] ^= 0x40
    elif kind == "magic":
        bad[0] ^= 0x20
    else:
        sys.exit(f"unknown corruption {kind}")
    data[at: at + len(blob)] = bad
    open(out_elf, "wb").write(data)
    open(out_blob, "wb").write(bad)


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] == "report":
        report(*sys.argv[2:])
    elif len(sys.argv) == 7 and sys.argv[1] == "corrupt":
        corrupt(*sys.argv[2:])
    else:
        sys.exit(__doc__)
