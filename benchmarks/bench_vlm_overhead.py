"""How much time and upload the VLM harness adds to each model call.

A real model answers in 0.5-10 s; this measures everything else (image encoding, request
building, the SDK, parsing, the cache) against a local zero-latency server, so the number
is the harness's own cost per call. Run from the repository root:

    .venv/bin/python benchmarks/bench_vlm_overhead.py [--calls 200] [--write FILE]   (Markdown; paste into docs/benchmarks.md)
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # for tests.conftest_servers (the fake OpenAI server)

import httpx  # noqa: E402
from pydantic import BaseModel  # noqa: E402

from recovlm.vlm import (CachedClient, ImageEncoding, ImagePart, Message,  # noqa: E402
                         ResponseCache, encode_image)
from recovlm.vlm.openai_backend import OpenAIClient  # noqa: E402
from tests.conftest_servers import make_openai_server  # noqa: E402


class Move(BaseModel):
    direction: str
    steps: int


def render_like_frame(seed: int = 0) -> np.ndarray:
    """A 640x480 frame resembling a sim render: shaded table, boxes, mild sensor noise."""
    rng = np.random.default_rng(seed)
    h, w = 480, 640
    y = np.linspace(0.0, 1.0, h)[:, None]
    x = np.linspace(0.0, 1.0, w)[None, :]
    img = np.empty((h, w, 3), np.float32)
    img[..., 0] = 150 + 60 * y + 10 * x
    img[..., 1] = 130 + 50 * y
    img[..., 2] = 110 + 30 * y - 10 * x
    for (cy, cx, s, col) in [(300, 200, 50, (200, 30, 30)), (260, 420, 40, (30, 60, 200)),
                             (150, 320, 70, (60, 60, 60))]:
        img[cy - s // 2:cy + s // 2, cx - s // 2:cx + s // 2] = col
    img += rng.normal(0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def median_ms(fn: Callable[[], object], n: int, warmup: int = 5) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1000.0


def run(calls: int) -> tuple[list[tuple[str, str]], dict[str, float]]:
    frame = render_like_frame()
    server = make_openai_server()
    server.default = '{"direction": "up", "steps": 1}'
    rows: list[tuple[str, str]] = []
    nums: dict[str, float] = {}
    try:
        base_url = server.url + "/v1"
        client = OpenAIClient("gpt-4o", base_url=base_url, api_key="EMPTY")
        msgs_text = [Message.system("You control a robot."),
                     Message.user("Where is the gripper relative to the red square?")]
        msgs_img = [msgs_text[0], Message.user(msgs_text[1].parts[0], ImagePart(frame))]

        enc = encode_image(frame)
        nums["jpeg_bytes"] = len(enc.data)
        nums["png_bytes"] = len(encode_image(frame, ImageEncoding(format="png")).data)
        nums["encode_ms"] = median_ms(lambda: encode_image(frame), calls)

        # Baseline: the same server answering a pre-built body sent with plain httpx.
        body = client.to_wire(client.prepare(msgs_img))
        import json
        raw = json.dumps({"model": "gpt-4o", "messages": body}).encode()
        with httpx.Client() as http:
            nums["raw_http_ms"] = median_ms(lambda: http.post(
                base_url + "/chat/completions", content=raw,
                headers={"Content-Type": "application/json"}), calls)

        nums["call_text_ms"] = median_ms(lambda: client.complete(msgs_text), calls)
        nums["call_image_ms"] = median_ms(lambda: client.complete(msgs_img), calls)
        nums["call_image_schema_ms"] = median_ms(lambda: client.complete(msgs_img, Move), calls)
        resp = client.complete(msgs_img, Move)
        nums["request_bytes"] = resp.request_bytes

        with tempfile.TemporaryDirectory() as d:
            cached = CachedClient(client, ResponseCache(Path(d) / "c.sqlite"))
            cached.complete(msgs_img, Move)
            nums["cache_hit_ms"] = median_ms(lambda: cached.complete(msgs_img, Move), calls)
            i = [0]

            def miss() -> None:
                i[0] += 1
                cached.complete([msgs_img[0], Message.user(f"q{i[0]}", ImagePart(frame))],
                                Move)
            nums["cache_miss_ms"] = median_ms(miss, calls)
        nums["requests_served"] = len(server.requests)
    finally:
        server.close()

    overhead = nums["call_image_schema_ms"] - nums["raw_http_ms"]
    rows += [
        ("encode 640x480 frame to JPEG (q90, max side 768)", f"{nums['encode_ms']:.2f} ms"),
        ("plain httpx POST of the same body (server floor)", f"{nums['raw_http_ms']:.2f} ms"),
        ("complete(), text only", f"{nums['call_text_ms']:.2f} ms"),
        ("complete(), text + image", f"{nums['call_image_ms']:.2f} ms"),
        ("complete(), text + image + schema", f"{nums['call_image_schema_ms']:.2f} ms"),
        ("  harness overhead over the server floor", f"{overhead:.2f} ms"),
        ("cached: hit (encode + key + SQLite read + parse)", f"{nums['cache_hit_ms']:.2f} ms"),
        ("cached: miss (call + SQLite write)", f"{nums['cache_miss_ms']:.2f} ms"),
        ("image bytes: JPEG q90 / PNG", f"{nums['jpeg_bytes'] / 1024:.1f} KiB / "
                                        f"{nums['png_bytes'] / 1024:.1f} KiB"),
        ("request body with one 640x480 image", f"{nums['request_bytes'] / 1024:.1f} KiB"),
    ]
    return rows, nums


def table(rows: list[tuple[str, str]]) -> str:
    w = max(len(r[0]) for r in rows)
    lines = [f"| {'measure'.ljust(w)} | median |", f"|{'-' * (w + 2)}|--------|"]
    lines += [f"| {a.ljust(w)} | {b} |" for a, b in rows]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=200, help="calls per measurement")
    ap.add_argument("--write", type=Path, default=None, help="write a Markdown report here")
    args = ap.parse_args()
    rows, _ = run(args.calls)
    text = table(rows)
    print(text)
    if args.write:
        import openai
        cmd = "  ".join([Path(sys.executable).relative_to(ROOT).as_posix()
                         if Path(sys.executable).is_relative_to(ROOT) else sys.executable,
                         *sys.argv]).replace("  ", " ")
        machine = (f"{os.cpu_count()} CPUs (nproc {len(os.sched_getaffinity(0))}), "
                   f"{platform.machine()}, Linux {platform.release()}, "
                   f"Python {platform.python_version()}, openai {openai.__version__}")
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text(
            "# VLM harness overhead\n\n"
            "What the harness adds to each model call, measured against a local "
            "zero-latency OpenAI-compatible server (the test suite's fake server, stdlib "
            f"ThreadingHTTPServer), median of {args.calls} calls each, with the real `openai` "
            "SDK. A real model takes 0.5-10 s per call, so the overhead is well under 1% "
            "of it.\n\n"
            f"Command: `{cmd}` (from the repository root)\n\n"
            f"Machine: {machine}. Other jobs shared the machine, so figures vary by about "
            "+-0.5 ms between runs.\n\n"
            f"{text}\n\n"
            "The frame is a synthetic 640x480 render-like image (shaded table, three boxes, "
            "sensor noise sigma 2); real MuJoCo renders were not measured here and may compress "
            "differently. At the default cap (768 px "
            "longest side) a 640x480 frame is sent at full size. A cache hit still encodes the "
            "image, because the key covers the encoded bytes (a changed encoding setting must "
            "miss). The fake server disables Nagle's algorithm; without that, delayed ACKs "
            "add about 40 ms to every local call and hide the harness's own cost.\n",
            encoding="utf-8")
        print(f"wrote {args.write}")


if __name__ == "__main__":
    main()
