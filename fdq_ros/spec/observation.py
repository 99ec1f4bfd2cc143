"""The observation vector from its input streams: one function for the converter and the policy node.

Both hold the latest values of each input stream (`spec.observation_streams`: the observation topics
as `topic_reader` reads them, then one composed transform per tf chain, `fdq_ros.spec.tf`) and turn
them into the spec's observation with `observation_assembler(spec)`: the streams' values put in spec
order, then each derived block (`difference: [a, b]`) computed as a - b in float64 from the values as
read. The same code on the same messages gives the same observation, bit for bit, in the dataset
and at deployment (test_real_logs checks it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from fdq_ros.spec.task_spec import TaskSpec

Values = tuple[float, ...]
Assembler = Callable[[Sequence[Values]], Values]


def stream_positions(spec: TaskSpec) -> list[tuple[int, ...]]:
    """Per input stream (spec.observation_streams order): the observation positions its values fill."""
    return [*(layout.index for layout in spec.observation_layout.values()),
            *(chain.index for chain in spec.tf_layout.values())]


def observation_assembler(spec: TaskSpec) -> Assembler:
    """`assemble(parts) -> observation`: parts[k] is the latest values of stream k (a tuple of floats).

    The returned function is specialised for the spec: the streams' concatenation as it is when it
    already is the spec order and nothing is derived (the common case), else one gather.
    """
    source: dict[int, int] = {}  # observation position -> index into the streams' concatenation
    n = 0
    for positions in stream_positions(spec):
        for p in positions:
            source[p] = n
            n += 1
    diffs: list[tuple[int, int]] = []
    for dest, a, b in spec.differences:
        for k in range(dest.stop - dest.start):
            source[dest.start + k] = n + len(diffs)
            diffs.append((source[a.start + k], source[b.start + k]))
    order = [source[i] for i in range(spec.obs_dim)]
    if not diffs and order == list(range(spec.obs_dim)):
        def concatenated(parts: Sequence[Values]) -> Values:
            return parts[0] if len(parts) == 1 else sum(parts, ())

        return concatenated

    def gathered(parts: Sequence[Values]) -> Values:
        flat = parts[0] if len(parts) == 1 else sum(parts, ())
        if diffs:
            flat = flat + tuple([flat[i] - flat[j] for i, j in diffs])
        return tuple([flat[i] for i in order])

    return gathered
