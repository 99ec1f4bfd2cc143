"""Poses from tf: the spec's tf chains composed from /tf and /tf_static, for the converter and the
policy node alike.

In ROS the end-effector and object poses usually live in tf (tf2_msgs/msg/TFMessage on /tf, static
ones once on /tf_static), not on topics of their own. A tf feature of the task spec names two frames
(`tf: {parent: world, child: panda_hand}`); `TfChains` keeps the latest transform of every edge it
is fed, finds the path between the two frames in the tree (through their common ancestor), and
composes it — rotations with scipy's `Rotation`, not hand-rolled quaternion code.

Timing. A chain's composed transform is emitted when one of its dynamic (/tf) edges changes, stamped
with the newest dynamic stamp on the path (plus the /tf topic's delay): the moment the composed
value first existed, so holding it never uses a transform from after a step (the no-future-leakage
rule of docs/task_spec.md). It is emitted only while every dynamic edge on the path is within the
/tf topic's `max_age_s` of that stamp, so a chain whose slower part stops goes stale. A chain made of
static transforms only is a constant, not an observation: `static_only` tells, and the converter
refuses it. Transforms of one edge are assumed to arrive in stamp order (as tf publishers send them);
a transform older than the edge's latest is ignored, as tf2 buffers would not make it the latest.

Both users feed messages in arrival order: the converter in the bag's log-time order, the policy
node as its subscriptions deliver them, so they compose the same values from the same messages.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from fdq_core.errors import FdqError
from fdq_ros.spec.task_spec import TaskSpec, TfLayout

Values = tuple[float, ...]


class TfLookupError(FdqError, ValueError):
    """A tf chain of the spec cannot be composed from what tf holds (a frame that never appears)."""


@dataclass(slots=True)
class _Edge:
    """The latest transform of one parent -> child edge."""

    parent: str
    stamp: int
    static: bool
    translation: np.ndarray  # (3,) float64
    rotation: Rotation


class TfChains:
    """Feed /tf and /tf_static messages with `add`; it returns the composed transforms of the spec's
    chains (`spec.tf_layout`, in that order) that changed.

    `header_stamps`: place transforms by their header stamps (else by the `stamp` `add` is given,
    the receive time); `delay_ns` is added to either; `max_age_ns` bounds how far apart the dynamic
    edges of one chain may be (the /tf topic's hold window).
    """

    def __init__(self, chains: Iterable[TfLayout], *, header_stamps: bool = True, delay_ns: int = 0,
                 max_age_ns: int) -> None:
        self.chains = list(chains)
        self.header_stamps = header_stamps
        self.delay_ns = delay_ns
        self.max_age_ns = max_age_ns
        self.edges: dict[str, _Edge] = {}  # child frame -> its edge (tf: one parent per frame)
        self._paths: list[list[tuple[str, bool]] | None] = [None] * len(self.chains)  # (edge child, inverted)
        self._uses: list[set[str]] = [set() for _ in self.chains]  # edge children on each path
        self.emitted = [0] * len(self.chains)
        self.ignored_old = 0  # transforms older than their edge's latest

    @classmethod
    def for_spec(cls, spec: TaskSpec, topic_stamps: bool | None = None) -> TfChains:
        """The spec's chains with the /tf topic's timing (`alignment.topics./tf`)."""
        from fdq_ros.spec.task_spec import TF_TOPIC

        timing = spec.timing(TF_TOPIC)
        header = timing.stamp == "header" if topic_stamps is None else topic_stamps
        return cls(spec.tf_layout.values(), header_stamps=header, delay_ns=round(timing.delay_s * 1e9),
                   max_age_ns=round(timing.max_age_s * 1e9))

    # -- input ---------------------------------------------------------------------------------------

    def add(self, msg: Any, static: bool, stamp: int = 0) -> list[tuple[int, int, Values]]:
        """One TFMessage (`static`: from /tf_static); returns (chain index, stamp ns, values) for each
        chain it changed, values in TRANSFORM_FIELDS order picked by the chain's layout."""
        changed: set[str] = set()
        new_frame = False
        for tr in msg.transforms:
            child = tr.child_frame_id.lstrip("/")
            parent = tr.header.frame_id.lstrip("/")
            if self.header_stamps:
                st = tr.header.stamp
                t = st.sec * 1_000_000_000 + st.nanosec + self.delay_ns
            else:
                t = stamp + self.delay_ns
            old = self.edges.get(child)
            if old is not None and not static and not old.static and t < old.stamp:
                self.ignored_old += 1
                continue
            if old is None or old.parent != parent:
                new_frame = True
            tl, q = tr.transform.translation, tr.transform.rotation
            self.edges[child] = _Edge(parent, t, static, np.array([tl.x, tl.y, tl.z], dtype=np.float64),
                                      Rotation.from_quat([q.x, q.y, q.z, q.w]))
            changed.add(child)
        if new_frame:
            self._resolve()
        out = []
        for k, uses in enumerate(self._uses):
            if uses & changed:
                got = self._compose(k)
                if got is not None:
                    self.emitted[k] += 1
                    out.append((k, *got))
        return out

    # -- the tree --------------------------------------------------------------------------------------

    def _ancestors(self, frame: str) -> list[str]:
        """frame, its parent, ..., the root (stops at a cycle)."""
        out = [frame]
        while out[-1] in self.edges and len(out) <= len(self.edges):
            out.append(self.edges[out[-1]].parent)
        return out

    def _resolve(self) -> None:
        for k, chain in enumerate(self.chains):
            up_child = self._ancestors(chain.child)
            up_parent = self._ancestors(chain.parent)
            common = next((f for f in up_child if f in set(up_parent)), None)
            if common is None:
                self._paths[k], self._uses[k] = None, set()
                continue
            # parent -> common: edges walked backwards (inverted); common -> child: forwards.
            down = up_parent[: up_parent.index(common)]
            path = [(f, True) for f in down] + [(f, False) for f in reversed(up_child[: up_child.index(common)])]
            self._paths[k] = path
            self._uses[k] = {f for f, _inv in path}

    def static_only(self, k: int) -> bool:
        """Chain k is resolved and made of /tf_static transforms only (a constant)."""
        path = self._paths[k]
        return path is not None and all(self.edges[f].static for f, _inv in path)

    def _compose(self, k: int) -> tuple[int, Values] | None:
        path = self._paths[k]
        assert path is not None
        edges = [self.edges[f] for f, _inv in path]
        dynamic = [e.stamp for e in edges if not e.static]
        if not dynamic:
            return None  # a constant: never emitted (see static_only)
        newest = max(dynamic)
        if newest - min(dynamic) > self.max_age_ns:
            return None  # one part of the chain is too old to pair with the newest
        rot = Rotation.identity()
        pos = np.zeros(3)
        for (_f, inverted), e in zip(path, edges, strict=True):
            if inverted:  # T_parent<-child inverted: rotation R^-1, translation -R^-1 t
                r_inv = e.rotation.inv()
                pos = pos + rot.apply(-r_inv.apply(e.translation))
                rot = rot * r_inv
            else:
                pos = pos + rot.apply(e.translation)
                rot = rot * e.rotation
        full = (*pos.tolist(), *rot.as_quat().tolist())
        pick = self.chains[k].pick
        return newest, tuple([full[i] for i in pick])

    def describe(self) -> str:
        """The edges tf holds, for error messages: `world -> panda_link0 (static), ...`."""
        if not self.edges:
            return "no transforms at all"
        return ", ".join(f"{e.parent} -> {c}{' (static)' if e.static else ''}" for c, e in sorted(self.edges.items()))

    def missing_error(self, k: int, where: str) -> TfLookupError:
        """Why chain k never produced a pose, naming the frames tf does hold."""
        chain = self.chains[k]
        if self.static_only(k):
            return TfLookupError(
                f"{where}: {chain.stream} is made of /tf_static transforms only, a constant, not an "
                f"observation -> look up a frame that moves (a /tf transform on the chain)")
        if self._paths[k] is None:
            frames = sorted({*self.edges, *(e.parent for e in self.edges.values())})
            return TfLookupError(
                f"{where}: tf never connects {chain.parent!r} and {chain.child!r}; frames seen: "
                f"{', '.join(frames) or 'none'} ({self.describe()}) -> fix the tf parent/child of the spec's "
                f"{', '.join(f.name for f in chain.features)}")
        return TfLookupError(
            f"{where}: {chain.stream}: its /tf transforms were never within max_age_s "
            f"({self.max_age_ns / 1e9:g} s) of each other -> raise alignment.topics./tf.max_age_s")
