"""The service manifest: each service of the stack declares itself once.

A service is one folder ``services/<name>/`` whose ``service.py`` holds ``SERVICE``, a
:class:`ServiceSpec`; :func:`services` finds them (importing only those small files, as
the terrain backends are found).  Everything that lists the stack's services derives
from the specs: ``rca``'s service commands, ``rca up``'s processes and their start and
stop order, the monitor's services and main keys, the bus identities, the config
sections, and the key table's producer and consumer columns (with the cores' ``INPUTS``).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache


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
    section: tuple[str, str] | None = None   # its config table: (name, "module:Model")
    main_output: str | None = None   # the key whose rate says it works (rca up, status)
    #: the key that says so when it does not publish ``main_output`` at all (the sim as a
    #: ROS 2 robot: its sensors are on ROS, its ground truth on our keys)
    other_output: str | None = None
    watched: bool = False         # rca status lists it even while it is down
    order: int = 50               # rca up starts lower first and stops in reverse
    #: ``rca up``'s arguments after ``rca <command>`` (before the bus flags), or None
    #: when this run does not start it
    launch: Callable[[argparse.Namespace], list[str] | None] | None = field(default=_always)

    @property
    def cli(self) -> str:
        return self.command or self.name

    @property
    def certificate(self) -> str | None:
        return self.name if self.identity is None else (self.identity or None)


@cache
def services() -> tuple[ServiceSpec, ...]:
    """Every ``services/<name>/service.py``'s ``SERVICE``, in start order."""
    import services as package

    found = []
    for info in pkgutil.iter_modules(package.__path__):
        if info.ispkg and importlib.util.find_spec(f"services.{info.name}.service"):
            spec = importlib.import_module(f"services.{info.name}.service").SERVICE
            if not isinstance(spec, ServiceSpec):
                raise TypeError(f"services/{info.name}/service.py: SERVICE is not a ServiceSpec")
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


def inputs(spec: ServiceSpec) -> tuple[str, ...]:
    """The keys a service reads: its core's inputs, or its declared ``reads``."""
    return tuple(load(spec.core).INPUTS) if spec.core else spec.reads


def outputs(spec: ServiceSpec) -> tuple[str, ...]:
    """The keys a service's core puts or answers."""
    if not spec.core:
        return ()
    core = load(spec.core)
    return tuple(core.OUTPUTS) + tuple(getattr(core, "ANSWERS", {}))
