"""The service manifest: each service of the stack declares itself once.

A service is one folder ``services/<name>/`` whose ``service.py`` holds ``SERVICE``, a
:class:`ServiceSpec`, declared as an ``rca.services`` entry point (pyproject.toml);
:func:`services` finds them (importing only those small files), so this module, at the
ground floor, imports nothing above it.  Everything that lists the stack's services derives
from the specs: ``rca``'s service commands, ``rca up``'s processes and their start and
stop order, the monitor's services and main keys, the bus identities, the config
sections, and the access rules and the key table's producer and consumer columns (with
the cores' ``INPUTS``, ``OUTPUTS``, ``ANSWERS`` and asked inputs).
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from typing import Any


def _always(_args: argparse.Namespace) -> list[str]:
    return []


@dataclass(frozen=True)
class ServiceSpec:
    name: str                     # the process: its stats, health and certificate name
    help: str                     # one line for ``rca --help``
    module: str                   # the command module: ``configure(parser)``, ``run(args)``
    command: str = ""             # ``rca <command>`` (default: the name)
    identity: str | None = None   # its certificate (default: the name); "" for none
    core: str | None = None       # "module:Class", the pure core: its INPUTS and OUTPUTS
    reads: tuple[str, ...] = ()   # keys a service without a core subscribes to
    answers: tuple[str, ...] = ()  # queryables a service without a core answers
    asks: tuple[str, ...] = ()    # queryables its node asks, besides its core's asked inputs
    section: tuple[str, str] | None = None   # its config table: (name, "module:Model")
    main_output: str | None = None   # the key whose rate says it works (rca up, status)
    #: the key that says so when it does not publish ``main_output`` at all (the sim as a
    #: ROS 2 robot: its sensors are on ROS, its ground truth on our keys)
    other_output: str | None = None
    watched: bool = False         # rca status lists it even while it is down
    #: it brings the sensors in (the sim, the vehicle's drivers): ``rca up`` starts it once
    #: every other service is up, so no service misses the first sensor message
    source: bool = False
    order: int = 50               # rca up starts lower first and stops in reverse
    #: ``rca up``'s arguments after ``rca <command>`` (before the bus flags), or None
    #: when this run does not start it
    launch: Callable[[argparse.Namespace], list[str] | None] | None = field(default=_always)
    #: the ``rca up`` option that asks for it, as ``(flag, add_argument keywords)``: the
    #: service declares the option its ``launch`` reads (``--view PORT``)
    up_option: tuple[str, dict[str, Any]] | None = None

    @property
    def cli(self) -> str:
        return self.command or self.name

    @property
    def certificate(self) -> str | None:
        return self.name if self.identity is None else (self.identity or None)


#: the entry-point group a package declares its services in (pyproject.toml)
GROUP = "rca.services"


@cache
def services() -> tuple[ServiceSpec, ...]:
    """Every installed service's ``SERVICE`` (the ``rca.services`` entry points: each
    ``services/<name>/service.py``), in start order."""
    from importlib.metadata import entry_points

    found = []
    for point in entry_points(group=GROUP):
        spec = point.load()
        if not isinstance(spec, ServiceSpec):
            raise TypeError(f"{point.value}: SERVICE is not a ServiceSpec")
        found.append(spec)
    return tuple(sorted(found, key=lambda s: (s.order, s.name)))


def service(name: str) -> ServiceSpec:
    for s in services():
        if s.name == name:
            return s
    raise KeyError(f"no service {name!r} (known: {', '.join(s.name for s in services())})")


def load(ref: str):
    """The object a "module:attribute" reference names."""
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def cores() -> dict[str, type]:
    """Each service's core class, by service name (imports the cores)."""
    return {s.name: load(s.core) for s in services() if s.core}


def _cores(spec: ServiceSpec) -> list[Any]:
    return [load(spec.core)] if spec.core else []


def inputs(spec: ServiceSpec) -> tuple[str, ...]:
    """The keys a service reads: its core's inputs, or its declared ``reads``."""
    if not spec.core:
        return spec.reads
    return tuple(dict.fromkeys(key for core in _cores(spec) for key in core.INPUTS))


def outputs(spec: ServiceSpec) -> tuple[str, ...]:
    """The keys a service's cores put."""
    return tuple(dict.fromkeys(key for core in _cores(spec) for key in core.OUTPUTS))


def answers(spec: ServiceSpec) -> tuple[str, ...]:
    """The queryables a service answers: its cores' ``ANSWERS``, or its declared ones."""
    return tuple(dict.fromkeys([key for core in _cores(spec)
                                for key in getattr(core, "ANSWERS", {})] + list(spec.answers)))


def asks(spec: ServiceSpec) -> tuple[str, ...]:
    """The queryables a service asks: its cores' asked inputs (the base's estop state) and
    its node's declared ``asks``."""
    return tuple(dict.fromkeys([i.ask for core in _cores(spec) for i in core.INPUTS.values()
                                if getattr(i, "ask", None)] + list(spec.asks)))
