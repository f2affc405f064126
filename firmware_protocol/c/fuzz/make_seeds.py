"""Writes libFuzzer seed files from the shared text vectors: make_seeds.py VECTORS_DIR OUT_DIR."""

import pathlib
import sys
from collections.abc import Iterator


def hex_lines(path: pathlib.Path, keyword: str) -> Iterator[bytes]:
    for line in pathlib.Path(path).read_text().splitlines():
        words = line.split()
        if len(words) == 2 and words[0] == keyword:
            yield b"" if words[1] == "-" else bytes.fromhex(words[1])


def main(vectors: str, out_dir: str) -> None:
    out = pathlib.Path(out_dir)
    streams = list(hex_lines(pathlib.Path(vectors) / "frames.txt", "stream"))
    records = list(hex_lines(pathlib.Path(vectors) / "records.txt", "hex"))
    seeds = {
        "fuzz_decoder": [bytes([1]) + s for s in streams] + [bytes([6]) + s for s in streams],
        "fuzz_record": [bytes([0]) + r for r in records] + [bytes([1]) + r for r in records],
        # [op, type, len, payload]: identify, a valid SET_CAL, commit, get stored, reboot.
        "fuzz_board": [bytes([0, 1, 2, 1, 1, 2, 4, 0, 0, 6, 0, 0, 4, 1, 2, 3, 0, 0, 0, 8, 0])],
    }
    for name, items in seeds.items():
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        for index, data in enumerate(items):
            (folder / f"seed{index:03d}").write_bytes(data)


if __name__ == "__main__":
    main(*sys.argv[1:3])
