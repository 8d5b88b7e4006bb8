"""Figures of a design sweep: modal frequencies and margins against each swept parameter."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_sweep", "plot_name"]


def plot_name(key: str) -> str:
    """File name of the plot of one swept key (``sweep_field_cooling_position_m_2.png``).

    Parameters
    ----------
    key : str
    """
    return "sweep_" + "".join(c if c.isalnum() else "_" for c in key).strip("_") + ".png"


def plot_sweep(columns: dict, params, out_dir) -> list[Path]:
    """One PNG per swept parameter: frequencies (Hz) above, margins (dB, deg) below.

    Parameters
    ----------
    columns : dict of str to array
        The sweep table's columns (``valid``, ``mode1_Hz``..., ``gain_margin_dB``...).
    params : sequence of SweepParameter
        The swept keys; with several, each line holds the other parameters fixed.
    out_dir : str or Path
        Where the PNGs go.

    Returns
    -------
    list of Path
    """
    from matplotlib.figure import Figure

    out = []
    valid = np.asarray(columns["valid"], dtype=bool)
    modes = [k for k in columns if k.startswith("mode") and k.endswith("_Hz")]
    for q in params:
        x = np.asarray(columns[q.key], dtype=float)
        others = [o for o in params if o is not q]
        groups: dict = {}
        for i in range(x.size):
            groups.setdefault(tuple(columns[o.key][i] for o in others), []).append(i)
        fig = Figure(figsize=(7, 6.5), layout="constrained")
        ax1, ax2 = fig.subplots(2, 1, sharex=True)
        for g, idx in list(groups.items())[:6]:
            idx = np.array([i for i in idx if valid[i]], dtype=int)
            if idx.size == 0:
                continue
            tag = ", ".join(f"{o.key}={v:g}" for o, v in zip(others, g, strict=True))
            for k in modes:
                y = np.asarray(columns[k], dtype=float)[idx]
                if np.all(np.isnan(y)):
                    continue
                ax1.plot(x[idx], y, marker="o", ms=3, label=f"{k[:-3]}" + (f" ({tag})" if tag else ""))
            ax2.plot(x[idx], np.asarray(columns["gain_margin_dB"], dtype=float)[idx], marker="o", ms=3,
                     label="gain margin (dB)" + (f" ({tag})" if tag else ""))
            ax2.plot(x[idx], np.asarray(columns["phase_margin_deg"], dtype=float)[idx], marker="s", ms=3,
                     label="phase margin (deg)" + (f" ({tag})" if tag else ""))
        bad = x[~valid]
        for b in bad:
            for ax in (ax1, ax2):
                ax.axvline(b, color="0.7", lw=0.8, ls=":")
        ax1.set_ylabel("modal frequency (Hz)")
        ax1.set_title(f"sweep of {q.key}" + (" (dotted: invalid points)" if bad.size else ""))
        ax1.legend(fontsize=7, ncol=2)
        ax2.set_ylabel("margin (dB, deg)")
        ax2.set_xlabel(q.key + " (file units)")
        ax2.legend(fontsize=7)
        for ax in (ax1, ax2):
            ax.grid(True, alpha=0.3)
        path = Path(out_dir) / plot_name(q.key)
        fig.savefig(path, dpi=110)
        out.append(path)
    return out
