"""Shipped network profiles: one TOML file per profile, in the form of a ``[network]`` section.

Each file's header says where its numbers come from. They are representative values from
published typical figures and physics, not measurements of any particular network.

This package only finds and reads the files; :mod:`config.network` resolves them (it imports
this package, never the other way round).
"""

from __future__ import annotations

import tomllib
from importlib import resources
from typing import Any

from ncs.core.validation import FieldError, show


def list_profiles() -> list[str]:
    """The names of the shipped profiles, sorted."""
    return sorted(entry.name.removesuffix(".toml") for entry in resources.files(__name__).iterdir()
                  if entry.name.endswith(".toml"))


def profile_data(name: str) -> dict[str, Any]:
    """The plain ``[network]`` section that the shipped profile ``name`` is written as.

    Raises :class:`~core.validation.FieldError` about ``profile`` for an unknown name.
    """
    available = list_profiles()
    if name not in available:
        raise FieldError("profile", f"expected one of {', '.join(available)}, got {show(name)}")
    data = tomllib.loads(resources.files(__name__).joinpath(f"{name}.toml").read_text(encoding="utf-8"))
    if "profile" in data:  # pragma: no cover - the shipped files are tested
        raise FieldError("profile", f"expected no profile in profile {name} (a profile may not name another), "
                                    f"got {show(data['profile'])}")
    return data
