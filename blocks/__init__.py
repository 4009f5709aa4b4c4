"""The block library: every block type a diagram can name.

Blocks never import :mod:`runner`; the engine knows them only through the
interface in :mod:`blocks.base`.
"""

#: Modules whose Block subclasses are diagram block types (by class name).
BLOCK_MODULES = (
    "blocks.sources",
    "blocks.math",
    "blocks.function",
    "blocks.dynamics",
    "blocks.disturbances",
    "blocks.control",
    "blocks.feedback",
    "blocks.observers",
    "blocks.plants.arm",
    "blocks.plants.pendulum",
    "blocks.plants.satellite",
    "blocks.plants.mass",
    "blocks.plants.ballbeam",
    "blocks.plants.vtol",
    "blocks.fmu",
)
