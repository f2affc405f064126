"""Throughput of the frame decoder the drivers use, on a long stream of SAMPLE frames.

    python bench/protocol.py [--frames 1000000] [--runs 5] [--chunk 4096]

Measures, as medians of several runs on one core, side by side in one run (the runs take turns, so a busy
machine slows all of them alike):
  * the baseline: a plain loop over the same frames, already split at their delimiters, doing
    cobs.decode + binascii.crc_hqx + struct.unpack per frame (what a hand-written reader would do);
  * FrameDecoder.feed() alone, and the drivers' path (FrameDecoder.feed_bodies() + split_samples(): bytes
    to sample columns, what ProtocolBoard does per read), with the stream cut into --chunk byte reads, so
    resync and counters are exercised as in real use; each as a ratio to the baseline;
  * the whole board path: ProtocolBoard.read_samples() (framer, protocol client, unit conversion to Sample
    objects) on an in-memory transport that hands out one piece per read;
  * how many times over that covers a 12 Mbit/s USB full-speed link packed with SAMPLE frames;
  * the `cobs` package against the pure-Python COBS, side by side: raw decode/encode of SAMPLE bodies and
    the whole decoder with each backend.
Last line: `protocol_decode: <N> frames/s` (feed + decode_samples).
"""

import argparse
import random
import statistics
import struct
import sys
import time
from binascii import crc_hqx
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from firmware_protocol import cobs_codec, framing  # noqa: E402
from firmware_protocol.framing import FrameDecoder  # noqa: E402
from firmware_protocol.messages import Sample, encode_message  # noqa: E402
from firmware_protocol.samples import decode_samples, split_samples  # noqa: E402

from devices.drivers.protocol import ProtocolBoard  # noqa: E402
from devices.transports.memory import MemoryTransport  # noqa: E402

USB_FULL_SPEED_BYTES_PER_S = 12e6 / 8


def sample_stream(count, seed=1):
    """`count` realistic SAMPLE frames (noisy small counts, mag every other sample) as one byte string."""
    rng = random.Random(seed)
    frames = []
    for n in range(count):
        accel = (rng.randint(-300, 300), rng.randint(-300, 300), -16384 + rng.randint(-300, 300))
        gyro = tuple(rng.randint(-200, 200) for _ in range(3))
        mag = (rng.randint(100, 400), rng.randint(-400, 400), rng.randint(200, 600))
        msg = Sample((n * 5000) & 0xFFFFFFFF, n & 0xFFFF, n & 1, accel, gyro, mag)
        frames.append(encode_message(msg, n & 0xFF))
    return b"".join(frames), frames


def median_rate(func, items, runs):
    """(median items/s, median seconds) of `runs` calls of func()."""
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    seconds = statistics.median(times)
    return items / seconds, seconds


def side_by_side(funcs, items, runs):
    """{name: (median items/s, median s)}; the functions take turns in every round."""
    times = {name: [] for name in funcs}
    for _ in range(runs):
        for name, func in funcs.items():
            start = time.perf_counter()
            func()
            times[name].append(time.perf_counter() - start)
    return {name: (items / statistics.median(t), statistics.median(t)) for name, t in times.items()}


def baseline_run(chunks, count):
    """The plain per-frame loop the decoder is judged against: COBS, CRC-16 and struct on every chunk."""
    layout = struct.Struct("<BBBIHB9hH")

    def run():
        decode, crc, unpack = cobs_codec.decode_raw, crc_hqx, layout.unpack_from  # locals: the tightest loop
        out = []
        append = out.append
        for chunk in chunks:
            body = decode(chunk)
            if crc(body[:-2], 0xFFFF) == body[-2] | body[-1] << 8:
                append(unpack(body))
        if len(out) != count:
            raise SystemExit(f"baseline lost frames: {len(out)} of {count}")
    return run


def driver_run(pieces, count):
    """What ProtocolBoard does per transport read: feed_bodies, then split_samples into columns."""
    def run():
        decoder = FrameDecoder()
        total = 0
        for piece in pieces:
            block, _others = split_samples(decoder.feed_bodies(piece))
            total += len(block)
        if total != count or decoder.crc_errors or decoder.framing_errors or decoder.seq_gaps:
            raise SystemExit(f"driver path lost frames: {total} of {count}, counters {decoder.counters()}")
    return run


class PieceEndpoint:
    """A board side for MemoryTransport that sends the prepared pieces, one per read, and ignores requests."""

    def __init__(self, pieces):
        self._pieces = iter(pieces)
        self.exhausted = False

    def receive(self, data):
        pass

    def transmit(self, timeout):
        piece = next(self._pieces, b"")
        self.exhausted = not piece
        return piece


def board_run(pieces, count):
    """ProtocolBoard.read_samples() over the pieces: framer, client and the conversion to SI Sample objects."""
    def run():
        endpoint = PieceEndpoint(pieces)
        board = ProtocolBoard(MemoryTransport(endpoint), identify=False)
        total = 0
        while total < count and not endpoint.exhausted:  # a generous timeout: a busy machine may pause us
            total += len(board.read_samples(timeout=1.0))
        if total != count or board.dropped_samples:
            raise SystemExit(f"board path lost samples: {total} of {count}, dropped {board.dropped_samples}")
    return run


def decode_run(pieces, count, with_samples):
    def run():
        decoder = FrameDecoder()
        total = 0
        for piece in pieces:
            frames = decoder.feed(piece)
            if with_samples:
                total += len(decode_samples(frames))
            else:
                total += len(frames)
        if total != count or decoder.crc_errors or decoder.framing_errors or decoder.seq_gaps:
            raise SystemExit(f"decoder lost frames: {total} of {count}, counters {decoder.counters()}")
    return run


def with_backend(decode, func):
    """Run func with FrameDecoder using `decode` as its COBS decoder."""
    def run():
        saved = framing.decode_raw
        framing.decode_raw = decode
        try:
            func()
        finally:
            framing.decode_raw = saved
    return run


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--chunk", type=int, default=4096, help="bytes per feed() call (one transport read)")
    args = parser.parse_args(argv)

    stream, frames = sample_stream(args.frames)
    frame_size = len(stream) / args.frames
    pieces = [stream[i:i + args.chunk] for i in range(0, len(stream), args.chunk)]
    usb_frames = USB_FULL_SPEED_BYTES_PER_S / frame_size
    print(f"stream: {args.frames} SAMPLE frames, {len(stream) / 1e6:.1f} MB, {frame_size:.1f} bytes/frame on the wire, "
          f"fed in {args.chunk}-byte pieces; COBS backend: {cobs_codec.BACKEND}")
    print(f"USB full speed (12 Mbit/s) packed with SAMPLE frames: {usb_frames:,.0f} frames/s")

    chunks = [f[:-1] for f in frames]
    rates = side_by_side({
        "baseline": baseline_run(chunks, args.frames),
        "feed": decode_run(pieces, args.frames, False),
        "feed_decode_samples": decode_run(pieces, args.frames, True),
        "driver": driver_run(pieces, args.frames),
    }, args.frames, args.runs)
    base = rates["baseline"][0]
    labels = {
        "baseline": "baseline: cobs + crc_hqx + struct loop",
        "feed": "FrameDecoder.feed",
        "feed_decode_samples": "feed + decode_samples (Frame objects)",
        "driver": "drivers' path: feed_bodies + split",
    }
    print(f"side by side, median of {args.runs} rounds:")
    for name, (rate, seconds) in rates.items():
        print(f"  {labels[name]:40s} {rate:12,.0f} frames/s  {len(stream) / seconds / 1e6:6.1f} MB/s  "
              f"{rate / base:5.2f}x baseline  {rate / usb_frames:5.1f}x USB full speed")
    full_rate = rates["driver"][0]

    board_count = min(args.frames, 200_000)  # Sample objects cost far more than decoding: a slice is enough
    board_stream = b"".join(frames[:board_count])
    board_pieces = [board_stream[i:i + args.chunk] for i in range(0, len(board_stream), args.chunk)]
    board_rate, _ = median_rate(board_run(board_pieces, board_count), board_count, args.runs)
    print(f"board path on {board_count} frames, median of {args.runs}: ProtocolBoard.read_samples "
          f"{board_rate:12,.0f} samples/s  {board_rate / usb_frames:5.1f}x USB full speed")

    # COBS: package vs pure Python, same run, same data (a slice keeps the pure-Python side quick).
    count = min(args.frames, 200_000)
    chunks = [f[:-1] for f in frames[:count]]
    bodies = [cobs_codec.decode_raw(c) for c in chunks]
    joined = b"".join(frames[:count])
    sub_pieces = [joined[i:i + args.chunk] for i in range(0, len(joined), args.chunk)]
    print(f"COBS on {count} SAMPLE bodies ({len(bodies[0])} bytes each), median of {args.runs}:")
    results = {}
    for label, decode, encode in (("cobs package", cobs_codec.decode_raw, cobs_codec.encode_raw),
                                  ("pure Python", cobs_codec.py_decode, cobs_codec.py_encode)):
        dec_rate, _ = median_rate(lambda: list(map(decode, chunks)), count, args.runs)
        enc_rate, _ = median_rate(lambda: list(map(encode, bodies)), count, args.runs)
        whole, _ = median_rate(with_backend(decode, decode_run(sub_pieces, count, True)), count, args.runs)
        results[label] = (dec_rate, enc_rate, whole)
        print(f"  {label:13s} decode {dec_rate:12,.0f}/s  encode {enc_rate:12,.0f}/s  "
              f"whole decoder path {whole:12,.0f} frames/s")
    pkg, py = results["cobs package"], results["pure Python"]
    print(f"  package / pure Python: decode {pkg[0] / py[0]:.1f}x, encode {pkg[1] / py[1]:.1f}x, "
          f"decoder path {pkg[2] / py[2]:.1f}x")
    print(f"protocol_board: {board_rate:.0f} samples/s")
    print(f"protocol_decode: {full_rate:.0f} frames/s")


if __name__ == "__main__":
    main()
