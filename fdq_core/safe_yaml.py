"""YAML from files and other people's files, read within a budget.

Why: a task spec is YAML, and it arrives inside datasets and policy files too. YAML's anchors and
aliases let 4 KB of text stand for 10^9 nodes (a "billion laughs"); PyYAML builds the aliased
objects shared, so loading is cheap, but everything that walks the result (the spec's fingerprint
serialises it) expands it: minutes and gigabytes, on a robot computer, from a policy file. So the
text's size and the number of nodes it stands for once aliases are expanded are counted on the
composed node graph, before any object is built, and a document over budget is refused.
"""

from __future__ import annotations

from typing import Any

import yaml

from fdq_core.errors import FdqError

# libyaml's safe loader where PyYAML has it (the same objects, ~10x faster)
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
MAX_BYTES = 1 << 20  # a task spec is a few KB; config files tens of KB
MAX_NODES = 100_000  # scalars, lists and mappings once aliases are expanded


class YamlBudgetError(FdqError, ValueError):
    """A YAML document larger than a configuration file can reasonably be, or one whose aliases
    expand past the node budget."""


def _expanded_nodes(root: yaml.Node, limit: int) -> int:
    """Nodes `root` stands for with every alias expanded, counted once per distinct node (memoised,
    so a bomb costs as many steps as it has distinct nodes); stops early past `limit`."""
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()

    def size(node: yaml.Node) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in open_nodes:
            raise YamlBudgetError("refers to itself through an alias (a recursive structure)")
        open_nodes.add(key)
        total = 1
        if isinstance(node, yaml.SequenceNode):
            for child in node.value:
                total += size(child)
                if total > limit:
                    break
        elif isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                total += size(k) + size(v)
                if total > limit:
                    break
        open_nodes.discard(key)
        sizes[key] = total
        return total

    try:
        return size(root)
    except RecursionError:
        raise YamlBudgetError("is nested too deeply") from None


def load_yaml(text: str | bytes, what: str, max_bytes: int = MAX_BYTES, max_nodes: int = MAX_NODES) -> Any:
    """`yaml.safe_load(text)` within the budget; `what` names the document in the error. YAML syntax
    errors stay `yaml.YAMLError` (the callers word them); an over-budget document raises
    YamlBudgetError."""
    if len(text) > max_bytes:
        raise YamlBudgetError(f"{what}: {len(text):,} bytes of YAML, more than the {max_bytes:,} a "
                              "configuration may have -> is it the right file?")
    loader = _LOADER(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        try:
            nodes = _expanded_nodes(node, max_nodes)
        except YamlBudgetError as exc:
            raise YamlBudgetError(f"{what}: {exc}: refused") from None
        if nodes > max_nodes:
            raise YamlBudgetError(f"{what}: its aliases expand to more than {max_nodes:,} YAML nodes (an alias "
                                  "bomb?): refused -> write the values out, or use fewer nested aliases")
        return loader.construct_document(node)
    finally:
        loader.dispose()
