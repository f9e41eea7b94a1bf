"""Baseline for agent/benches/integrate.rs: what a user would write with OpenCV.

Warps each of the 30 frames onto the virtual view with cv2.warpPerspective (plane homography,
bilinear) and averages them with a per-pixel count. Prints the median time in ms.
"""
import json
import pathlib
import sys
import time

import cv2
import numpy as np

d = pathlib.Path(sys.argv[1])
frames = np.fromfile(d / "frames.f32", dtype=np.float32).reshape(-1, 512, 512)
hs = [np.array(h, dtype=np.float64) for h in json.loads((d / "homographies.json").read_text())]
ones = np.ones((512, 512), np.float32)


def integrate():
    acc = np.zeros((512, 512), np.float32)
    cnt = np.zeros((512, 512), np.float32)
    for f, h in zip(frames, hs):
        # h maps virtual pixels to frame pixels: WARP_INVERSE_MAP samples the frame there.
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        acc += cv2.warpPerspective(f, h, (512, 512), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        cnt += cv2.warpPerspective(ones, h, (512, 512), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return np.where(cnt > 0.5, acc / np.maximum(cnt, 1e-6), 0)


integrate()
times = []
for _ in range(15):
    t = time.perf_counter()
    integrate()
    times.append((time.perf_counter() - t) * 1e3)
print(f"{sorted(times)[len(times) // 2]:.3f}")
