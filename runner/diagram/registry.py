"""Block type name -> block class.

Library types are the Block subclasses defined in the modules listed in
:data:`blocks.BLOCK_MODULES`, named by class name. A type written as an import
path, ``"package.module:ClassName"``, is a user block: it runs code from outside
the library, so it is loaded only when the caller allows it (``runner run
--allow-user-blocks``); a diagram from someone else must not run code by default.
"""

from __future__ import annotations

import difflib
import importlib
import inspect
import sys
from functools import cache
from pathlib import Path

from blocks import BLOCK_MODULES
from blocks.base import Block


class UnknownBlockType(LookupError):
    pass


@cache
def library() -> dict[str, type[Block]]:
    """Every library block type, by name."""
    types: dict[str, type[Block]] = {}
    for module_name in BLOCK_MODULES:
        module = importlib.import_module(module_name)
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if (issubclass(cls, Block) and cls.__module__ == module_name
                    and not inspect.isabstract(cls) and not getattr(cls, "abstract", False)
                    and not cls.__name__.startswith("_")):
                types[cls.type_name()] = cls
    return types


def resolve(type_name: str, *, allow_user_blocks: bool = False, search_dir: Path | None = None) -> type[Block]:
    """The class for ``type_name``; raises UnknownBlockType with a one-line reason."""
    if ":" in type_name:
        return _user_block(type_name, allow_user_blocks, search_dir)
    types = library()
    if type_name in types:
        return types[type_name]
    close = difflib.get_close_matches(type_name, types, n=3, cutoff=0.6)
    if not close:
        lowered = {name.lower(): name for name in types}
        close = [lowered[n] for n in difflib.get_close_matches(type_name.lower(), lowered, n=3, cutoff=0.6)]
    hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else " (`runner blocks` lists the types)"
    raise UnknownBlockType(f"unknown block type '{type_name}'{hint}")


def _user_block(type_name: str, allowed: bool, search_dir: Path | None) -> type[Block]:
    if not allowed:
        raise UnknownBlockType(
            f"block type '{type_name}' is user code; run with --allow-user-blocks to load it")
    module_name, _, class_name = type_name.partition(":")
    if search_dir is not None and str(search_dir) not in sys.path:
        sys.path.insert(0, str(search_dir))
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # any import failure of user code is the user's input error
        raise UnknownBlockType(f"cannot import user block module '{module_name}': {exc}") from None
    if not hasattr(module, class_name):
        blocks = [name for name, obj in vars(module).items() if inspect.isclass(obj) and issubclass(obj, Block)]
        close = difflib.get_close_matches(class_name, blocks, n=2)
        hint = f" (did you mean {' or '.join(map(repr, close))}?)" if close else ""
        raise UnknownBlockType(f"module '{module_name}' has no class '{class_name}'{hint}")
    cls = getattr(module, class_name)
    if not (inspect.isclass(cls) and issubclass(cls, Block)):
        raise UnknownBlockType(
            f"'{type_name}' is not a block class (a subclass of blocks.base.Block)")
    return cls
