"""What a class writes to a learner file: the declaration each saved class carries as ``_saved``.

:mod:`hhmm_gym.persistence` is a generic codec: it writes and reads any object of its
allow-list of classes from the attributes that class declares here, and asks the class how an
older file's entries become today's and how a loaded object is checked. A saved class says::

    class WindowDistanceStream:
        _saved = Saved(
            attributes={"horizon", "window", ...},
            caches={"_buffers_seen"},
            check=state_checks.windows,
        )

A dataclass declares ``_saved: ClassVar[Saved]`` (a plain annotation would make it a field),
and its fields are its attributes unless it names others.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Saved:
    """A saved class's state, as files hold it.

    Parameters
    ----------
    attributes : set of str
        What a file may hold of the object; anything else is refused on save and on load. Empty
        for a dataclass, whose fields are its attributes.
    caches : set of str
        Attributes never written (derived state, rebuilt on use or by ``restore``).
    renamed : mapping of str to str
        An older file's attribute name -> today's.
    dropped : set of str
        Attributes an older file may hold that the class no longer has (dropped on load).
    legacy : mapping of str to object
        Attributes added since files were first written -> the value that keeps an older file's
        behaviour (the class default would switch a saved learner to the new rules).
    methods : set of str
        Bound methods of the object a file may refer to (a callback another object holds).
    upgrade : callable, optional
        ``upgrade(entries) -> entries`` on the file's attribute entries (after ``renamed`` and
        ``dropped``, before anything is checked): an older file's values in today's terms.
    check : callable, optional
        ``check(fields, obj)``: what the loaded object's values must satisfy
        (:mod:`hhmm_gym.state_checks`); every attribute the file holds must be read by it.
    restore : callable, optional
        ``restore(obj)`` once every object is loaded and checked: caches set up again.
    """

    attributes: frozenset[str] = frozenset()
    caches: frozenset[str] = frozenset()
    renamed: Mapping[str, str] = field(default_factory=dict)
    dropped: frozenset[str] = frozenset()
    legacy: Mapping[str, Any] = field(default_factory=dict)
    methods: frozenset[str] = frozenset()
    upgrade: Callable[[dict[str, Any]], dict[str, Any]] | None = None
    check: Callable[[Any, Any], None] | None = None
    restore: Callable[[Any], None] | None = None

    def __post_init__(self) -> None:
        for name in ("attributes", "caches", "dropped", "methods"):
            object.__setattr__(self, name, frozenset(getattr(self, name)))
        overlap = self.attributes & self.caches
        if overlap:
            raise ValueError(f"Saved: {sorted(overlap)} are both saved and caches")
