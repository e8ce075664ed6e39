"""BeamformIt's sum stage written as the tool runs it, per hop, per channel, per sample (the slow reference)."""

from __future__ import annotations

import numpy as np


def slow_sum(x, S, T, delays, gain, noise, cfg, ref):
    """Stages 6-7 as the tool runs them: per hop, per channel, per sample."""
    C, n = x.shape
    out = np.zeros(n + 4 * S)
    g = np.full(C, 1 / C)
    locs, ws = [], []
    for k in range(T):
        bufs, reads, leads = [], [], []
        for c in range(C):
            start = k * S + delays[k, c]
            lead = max(0, -start)
            start = max(0, start)
            read = n - start if k == T - 1 else min(2 * S - lead, n - start)
            buf = np.zeros(lead + read)
            buf[lead:] = x[c, start : start + read]
            bufs.append(buf)
            reads.append(read)
            leads.append(lead)
        E = [float(np.dot(b[:r], b[:r])) or 1.0 for b, r in zip(bufs, reads, strict=True)]
        v = np.zeros(C)
        for a in range(C):
            for b in range(C):
                if a != b:
                    both = min(reads[a], reads[b])
                    v[a] += max(0.0, float(np.dot(bufs[a][:both], bufs[b][:both])) / (E[a] * E[b]))
        total = v[v > 0].sum()
        nonref = sum(v[c] for c in range(C) if v[c] > 0 and c != ref)
        if total == 0:
            v, total = np.full(C, 1 / C), 1.0
        loc = v / total
        w = np.zeros(C)
        for c in range(C):
            if not noise[k, c]:
                g[c] = 0.95 * g[c] + 0.05 * loc[c]
            w[c] = g[c] if cfg.do_adapt_weights else 1 / C
            if cfg.do_avoid_bad_frames and nonref > 0 and v[c] / nonref < 1 / (cfg.bad_frames_ratio * (C - 1)):
                w[c] = 0
        w = w / (w.sum() or 1.0)
        for c in range(C):
            step, gv, L = gain * w[c] / S, 0.0, len(bufs[c])
            for i in range(L):
                out[k * S + i] += bufs[c][i] * gv
                if i < S:
                    gv += step
                elif i >= L - S:
                    gv -= step
        locs.append(loc)
        ws.append(w)
    return out[:n], np.array(locs), np.array(ws)
