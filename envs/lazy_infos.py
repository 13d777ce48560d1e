"""A vector step's infos as a dict whose values are built only when a key is read.

Gymnasium's vector infos are a dict of arrays (``info[key]``, one value per env) and masks
(``info["_key"]``, which envs have the key). A pooled step of the compiled envs has every one
of those numbers in a few column arrays already (:mod:`tmskills.envs.pool`); turning them into
thirty-odd arrays each step was a quarter of the pool's serial (GIL-held) time, and a training
loop reads few of them, often none. :class:`LazyInfos` keeps a snapshot of the step's columns
and builds a key's array (the same dtype and values as the eager merge) the first time it is
read. It is a real ``dict`` (Gymnasium's wrappers assert it): every read through its methods,
``in``, ``len``, iteration, ``==``, ``{**infos}``, ``dict(infos)``, copying and pickling, sees
every key; a copy or pickle is a plain dict of built arrays.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

_MISSING = object()


class LazyInfos(dict):
    """A dict of a vector step's infos: ``builders`` maps each key (in the order a plain dict
    would hold them) to ``build(snapshot, key)``, called with this step's ``snapshot`` the
    first time the key is read. Setting or deleting a key works as on a dict."""

    __slots__ = ("_pending", "_order", "_snapshot")

    def __init__(self, builders: Mapping[str, Callable[[Any, str], Any]], snapshot: Any, order: tuple | None = None):
        super().__init__()
        self._pending = dict(builders)
        # The plain dict's key order (``tuple(builders)``, which a caller may pass); None: built.
        self._order: tuple | None = tuple(builders) if order is None else order
        self._snapshot = snapshot

    # -- building
    def _build(self, key):
        value = self._pending.pop(key)(self._snapshot, key)
        dict.__setitem__(self, key, value)
        return value

    def _build_all(self) -> None:
        """Every key built, held in the plain dict's order (keys set later after them)."""
        if self._order is None:
            return
        for key in list(self._pending):
            self._build(key)
        built = dict(dict.items(self))
        dict.clear(self)
        for key in self._order:
            if key in built:
                dict.__setitem__(self, key, built.pop(key))
        dict.update(self, built)
        self._order, self._snapshot = None, None

    # -- reads of one key
    def __getitem__(self, key):
        if key in self._pending:
            return self._build(key)
        return dict.__getitem__(self, key)

    def get(self, key, default=None):
        if key in self._pending:
            return self._build(key)
        return dict.get(self, key, default)

    def __contains__(self, key) -> bool:
        return key in self._pending or dict.__contains__(self, key)

    def __len__(self) -> int:
        return dict.__len__(self) + len(self._pending)

    # -- writes of one key
    def __setitem__(self, key, value) -> None:
        self._pending.pop(key, None)
        dict.__setitem__(self, key, value)

    def __delitem__(self, key) -> None:
        if self._pending.pop(key, _MISSING) is not _MISSING:
            if dict.__contains__(self, key):
                dict.__delitem__(self, key)
            return
        dict.__delitem__(self, key)

    def pop(self, key, *default):
        if key in self._pending:
            value = self._build(key)
            dict.__delitem__(self, key)
            return value
        return dict.pop(self, key, *default)

    def setdefault(self, key, default=None):
        if key in self._pending:
            return self._build(key)
        return dict.setdefault(self, key, default)

    # -- everything else: built first, then a dict's own
    def __iter__(self):
        self._build_all()
        return dict.__iter__(self)

    def __reversed__(self):
        self._build_all()
        return dict.__reversed__(self)

    def keys(self):
        self._build_all()
        return dict.keys(self)

    def values(self):
        self._build_all()
        return dict.values(self)

    def items(self):
        self._build_all()
        return dict.items(self)

    def copy(self) -> dict:
        self._build_all()
        return dict(dict.items(self))

    def popitem(self):
        self._build_all()
        return dict.popitem(self)

    def update(self, *args, **kwargs) -> None:
        self._build_all()
        dict.update(self, *args, **kwargs)

    def clear(self) -> None:
        self._pending.clear()
        self._order = self._snapshot = None
        dict.clear(self)

    def __eq__(self, other):
        self._build_all()
        return dict.__eq__(self, other)

    def __ne__(self, other):
        self._build_all()
        return dict.__ne__(self, other)

    __hash__ = None  # a dict's: unhashable

    def __or__(self, other):
        self._build_all()
        return dict.__or__(self, other)

    def __ror__(self, other):
        self._build_all()
        return dict.__ror__(self, other)

    def __ior__(self, other):
        self._build_all()
        dict.update(self, other)
        return self

    def __repr__(self) -> str:
        self._build_all()
        return dict.__repr__(self)

    def __reduce_ex__(self, protocol):  # copy, deepcopy and pickle: a plain dict
        self._build_all()
        return (dict, (dict(dict.items(self)),))

    def __reduce__(self):
        return self.__reduce_ex__(2)
