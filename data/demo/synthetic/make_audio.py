"""Writes audio.csv: 1 s of synthetic contact-microphone audio at 8 kHz (three AR(2)
regimes, two clicks above any sensible artefact threshold), for graphs/preprocess/audio.toml.
Synthetic, not a recording: python3 make_audio.py > audio.csv"""
import math
import random

random.seed(7)
rate = 8000
regimes = [(1.6, -0.8), (-0.9, 0.0), (0.5, 0.3)]
y1 = y2 = 0.0
print("t,mic")
for i in range(rate):
    a, b = regimes[i * len(regimes) // rate]
    y = a * y1 + b * y2 + random.gauss(0.0, 0.05)
    y1, y2 = y, y1
    value = 0.95 if i in (2000, 5000) else y
    print(f"{i / rate:.6f},{value:.5f}")
