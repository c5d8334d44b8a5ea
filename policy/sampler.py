"""Independent stream sampling (report eq. uniwam-sampling).

Every episode start frame t defines a window of its stream; a rule marks it active or idle
(nav: the base moves more than 0.05 m or 0.05 rad over the horizon; manip: the episode's
``active`` flags, else end-effector motion > 1 cm). Examples are drawn from

    q(d, i) = alpha_d / sum_d' alpha_d'  *  w_{d,i} / sum_j w_{d,j}

with the window weight ``w_{d,i} = pi_s * rho_a / n_{d,s,a}``: ``pi_s`` the stream share
(``nav_fraction``), ``rho_a`` the stream's idle share (``nav_idle_fraction`` 15 % for nav windows
with the base idle, ``idle_fraction`` 20 % for manip windows with the arms idle, the report's
values) or its complement, both renormalised over the classes present in source d, and n the
class size. The idle share is a set proportion of the stream's draws, whatever the number of idle
windows (the report words its 20 % / 15 % as a fraction of the windows' original probability;
with the share, a source whose idle windows are rare, like MAP-Data's stopped ends, still gets
its idle share). Within a batch,
duplicate windows and windows of one episode whose starts are closer than ``delta``
(``min_start_sep``) frames are rejected. The rows are then grouped by stream and packed.
Rejection biases the draws away from q(d, i) when a class has few separated starts for the
batch: on ``synthetic_episodes`` (T = 120, batch 64, delta 8) the manip idle share came out at
0.59 with 4 episodes per stream, 0.28 with 16 and 0.22 with 64, against 0.20 (nav idle: 0.24,
0.16, 0.14 against 0.15). Give a batch many episodes, or a smaller batch, where shares matter.

``joint_sampling=True`` is the ablation (report: (a)-(c), and (d) "joint"): a sample is a frame t
of a whole mobile-manipulation trajectory, and it supervises both streams there. Trajectories
are found by ``episode_id`` (the demo export writes ``<id>.nav.npz`` and ``<id>.manip.npz``,
frame-aligned); a pair gives two rows at the same t, its nav row and its manip row, and under
the joint-vector layouts ("unified", "concat") each row also carries the other stream's targets
(``Window.partner_target``). Samples are drawn uniformly over all (trajectory, t), with no source
normalisation, no stream share and no idle re-weighting, so the batches spend as much on
stationary commands as the trajectories do. An episode without a partner (navigation-only
MAP-Data, a fixed-base task) is a sample of its own stream alone, which the report's joint
designs could not use; ``n_unpaired`` counts such episodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .config import UniWAMConfig
from .data import EpisodeSource, Window, make_window, se2_relative

__all__ = ["StreamSampler", "window_is_active"]


def window_is_active(ep: dict, t: int, H: int) -> bool:
    T = ep["frames"].shape[0]
    e = min(t + H, T - 1)
    if ep["stream"] == "nav":
        d = se2_relative(ep["base_pose"][t].astype(np.float64),
                         ep["base_pose"][t + 1: e + 1].astype(np.float64))
        return bool(d.size and (np.hypot(d[:, 0], d[:, 1]).max() > 0.05
                                or np.abs(d[:, 2]).max() > 0.05))
    if "active" in ep:
        return bool(np.asarray(ep["active"])[t: e + 1].any())
    x = ep["eef"][t: e + 1]
    return bool(np.abs(x - x[:1]).max() > 0.01)


@dataclass
class _Index:
    ep: np.ndarray  # (N,) episode index
    start: np.ndarray  # (N,) start frame
    stream: np.ndarray  # (N,) 0 nav / 1 manip
    active: np.ndarray  # (N,) bool
    cdf: np.ndarray  # (N,) cumulative window weights in this source


class StreamSampler:
    def __init__(self, sources: Sequence[EpisodeSource], cfg: UniWAMConfig):
        if not sources:
            raise ValueError("StreamSampler needs at least one source")
        self.sources, self.cfg = list(sources), cfg
        tc = cfg.train
        H = cfg.model.horizon
        self.index: list[_Index] = []
        # joint sampling: per source, episode -> the other stream's episode of its trajectory
        self.partner: list[dict[int, int]] = []
        self.n_unpaired = 0
        for src in self.sources:
            partner = _pairs(src) if tc.joint_sampling else {}
            self.partner.append(partner)
            ep_i, st, sm, ac = [], [], [], []
            for i in range(len(src)):
                ep = src[i]
                if partner.get(i, i) < i:
                    continue  # a pair is indexed once, at its first episode
                self.n_unpaired += tc.joint_sampling and i not in partner
                T = ep["frames"].shape[0]
                for t in range(T - 1):
                    ep_i.append(i)
                    st.append(t)
                    sm.append(0 if ep["stream"] == "nav" else 1)
                    ac.append(window_is_active(ep, t, H))
            ep_i, st, sm, ac = map(np.asarray, (ep_i, st, sm, ac))
            if ep_i.size == 0:
                raise ValueError(f"source {getattr(src, 'name', '?')!r} has no windows")
            w = np.zeros(len(ep_i))
            if tc.joint_sampling:
                w[:] = 1.0
            else:
                pi = {0: tc.nav_fraction, 1: 1.0 - tc.nav_fraction}
                present = [s for s in (0, 1) if (sm == s).any()]
                zs = sum(pi[s] for s in present) or 1.0
                for s in present:
                    idle = tc.nav_idle_fraction if s == 0 else tc.idle_fraction
                    rho = {True: 1.0 - idle, False: idle}
                    cls = [a for a in (True, False) if ((sm == s) & (ac == a)).any()]
                    zr = sum(rho[a] for a in cls) or 1.0
                    for a in cls:
                        m = (sm == s) & (ac == a)
                        w[m] = pi[s] / zs * rho[a] / zr / m.sum()
            if w.sum() <= 0:
                raise ValueError(f"source {getattr(src, 'name', '?')!r}: all window weights 0 "
                                 f"(nav_fraction={tc.nav_fraction})")
            self.index.append(_Index(ep_i, st, sm, ac, np.cumsum(w) / w.sum()))
        if tc.joint_sampling:
            alpha = np.array([len(ix.ep) for ix in self.index], float)
        else:
            alpha = np.array([float(getattr(s, "weight", 1.0)) for s in self.sources])
        if (alpha <= 0).any():
            raise ValueError(f"source weights must be > 0, got {alpha.tolist()}")
        self.alpha_cdf = np.cumsum(alpha) / alpha.sum()

    def n_windows(self) -> int:
        return int(sum(len(ix.ep) for ix in self.index))

    def draw(self, rng: np.random.Generator, batch_size: int) -> list[tuple[int, int, int]]:
        """-> [(source, episode, start)] with no duplicate / delta-close windows."""
        delta = self.cfg.train.min_start_sep
        picked: list[tuple[int, int, int]] = []
        tries = 0
        while len(picked) < batch_size:
            tries += 1
            if tries > 200 * batch_size:
                raise ValueError(
                    f"cannot draw {batch_size} windows separated by min_start_sep={delta} "
                    f"from {self.n_windows()} windows; add data or lower the batch size")
            d = int(np.searchsorted(self.alpha_cdf, rng.random(), side="right"))
            d = min(d, len(self.index) - 1)
            ix = self.index[d]
            j = min(int(np.searchsorted(ix.cdf, rng.random(), side="right")), len(ix.ep) - 1)
            e, t = int(ix.ep[j]), int(ix.start[j])
            if any(pd == d and pe == e and abs(pt - t) < max(delta, 1) for pd, pe, pt in picked):
                continue
            rows = [(d, e, t)]
            if e in self.partner[d]:  # joint sampling: both streams of the trajectory at t
                rows.append((d, self.partner[d][e], t))
                if batch_size - len(picked) == 1:  # an odd last slot takes one of the two rows
                    rows = [rows[int(rng.integers(2))]]
            picked.extend(rows)
        return picked

    def window(self, d: int, e: int, t: int) -> Window:
        """The window of pick (source d, episode e, start t), with its partner's targets under
        joint sampling."""
        src = self.sources[d]
        pe = self.partner[d].get(e)
        return make_window(src[e], t, self.cfg, partner=None if pe is None else src[pe])

    def sample(self, rng: np.random.Generator, batch_size: int) -> list[Window]:
        return [self.window(d, e, t) for d, e, t in self.draw(rng, batch_size)]


def _pairs(src: EpisodeSource) -> dict[int, int]:
    """Episode index -> the index of the other stream's episode with the same ``episode_id``
    (both directions); episodes without one are left out."""
    by_id: dict[str, dict[str, int]] = {}
    frames: dict[int, int] = {}  # episode -> its frame count, so no episode is read twice
    for i in range(len(src)):
        ep = src[i]
        key = ep.get("episode_id")
        if key is None:
            continue
        streams = by_id.setdefault(str(key), {})
        if ep["stream"] in streams:
            raise ValueError(f"source {getattr(src, 'name', '?')!r}: two {ep['stream']} episodes "
                             f"share episode_id {key!r}")
        streams[ep["stream"]] = i
        frames[i] = ep["frames"].shape[0]
    out: dict[int, int] = {}
    for key, streams in by_id.items():
        if len(streams) == 2:
            a, b = streams["nav"], streams["manip"]
            Ta, Tb = frames[a], frames[b]
            if Ta != Tb:
                raise ValueError(f"episode_id {key!r}: its nav and manip episodes have {Ta} and {Tb} "
                                 f"frames; the two streams of one trajectory must be frame-aligned")
            out[a], out[b] = b, a
    return out
