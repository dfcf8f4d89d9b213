"""numpy's rfft on the same windows as segflow's features.dft, for nodes/benches/signal.rs.

usage: rfft.py SIGNAL.f64 WINDOW HOP KEEP OUT.f64
Reads little-endian f64 samples, tapers every window (periodic Hann, as segflow), takes
np.fft.rfft of all windows at once, keeps |X_k| for k < KEEP, writes them (window-major) and
prints the median seconds of 5 runs of the transform (reading excluded)."""
import sys
import time

import numpy as np

signal = np.fromfile(sys.argv[1], dtype="<f8")
window, hop, keep = (int(a) for a in sys.argv[2:5])
taper = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(window) / window)
times = []
for _ in range(5):
    started = time.perf_counter()
    windows = np.lib.stride_tricks.sliding_window_view(signal, window)[::hop]
    magnitudes = np.abs(np.fft.rfft(windows * taper, axis=1)[:, :keep])
    times.append(time.perf_counter() - started)
magnitudes.astype("<f8").tofile(sys.argv[5])
print(sorted(times)[len(times) // 2])
