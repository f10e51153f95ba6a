"""Adaptive (exchange) transcription: its row-by-row candidate search (vsplan.transcription).

The comparison with the uniform transcription on generated scenes and the dense oracle are in
tests/test_adaptive_vs_uniform.py.
"""

from __future__ import annotations

import numpy as np

from vsplan import transcription


def test_local_minima_are_found_row_by_row():
    """transcription.local_minima: interior strict minima below the threshold, per row."""
    w = np.linspace(0, 1, 101)
    slack = np.vstack([np.cos(6 * np.pi * w), w * 0 + 1.0, (w - 0.3) ** 2 - 0.01])
    got = transcription.local_minima(slack, np.array([0.0, 0.0, 0.0]))
    assert sorted(got) == [(0, 17), (0, 50), (0, 83), (2, 30)]
    sel = transcription.add_pairs(transcription.cover(3, 2), [(2, 0.3), (0, 0.5)])
    assert sel.w == (1 / 3, 0.3, 0.5, 2 / 3) or np.allclose(sel.w, (0.3, 1 / 3, 0.5, 2 / 3))
    assert sel.pairs == 3 + 3 + 2
