"""The base of every configuration section, its field types and its one-line errors.

Every section of the scenario is a :class:`ConfigModel`: a pydantic v2 model, frozen, strict
(a bool is not a number, an int field refuses 2.5, a str field refuses 3) and refusing unknown
keys. pydantic does the walking of the nested data and reports every problem with its location;
this module turns the first one into a :class:`~core.errors.ConfigError` of one line that names
the dotted path, what was expected and what was given::

    network.uplink.delay: expected a duration like "20ms", got "abc"
    controller.epsilom: unknown key; did you mean epsilon?

Values are shown as they would be written in TOML. Checks that a field type cannot express
(one field against another) raise :class:`FieldError` from a model validator, naming the field
relative to the model; the path of the model is put in front.
"""

from __future__ import annotations

import datetime
import difflib
import json
import math
import re
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Annotated, Any, ClassVar, Self

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    ValidationError,
    WithJsonSchema,
    model_validator,
)

from ncs.core.errors import ConfigError, ConstraintViolation


class FieldError(ConfigError):
    """A :class:`ConfigError` about the value at ``key`` (dotted, relative to where it was raised)."""

    def __init__(self, key: str, detail: str) -> None:
        super().__init__(f"{key}: {detail}" if key else detail)
        self.key = key
        self.detail = detail

    def under(self, prefix: str) -> FieldError:
        """The same error with ``prefix`` put in front of its key."""
        return FieldError(join_key(prefix, self.key), self.detail)


def show(value: Any) -> str:
    """``value`` as it would be written in TOML: ``"abc"``, ``true``, ``[1, 2]``, ``0.5``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(show(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k} = {show(v)}" for k, v in value.items()) + "}"
    if isinstance(value, datetime.date | datetime.time):  # TOML's dates and times, as TOML writes them
        return value.isoformat()
    return repr(value)


def join_key(prefix: str, key: str) -> str:
    """``network`` + ``uplink.delay`` → ``network.uplink.delay``; ``outages`` + ``[0]`` → ``outages[0]``."""
    if not prefix or not key:
        return prefix or key
    return f"{prefix}{key}" if key.startswith("[") else f"{prefix}.{key}"


def dotted(loc: Iterable[str | int]) -> str:
    """pydantic's location ``("network", "channels", 0, "rate")`` → ``network.channels[0].rate``."""
    out = ""
    for part in loc:
        out = join_key(out, f"[{part}]" if isinstance(part, int) else str(part))
    return out


def unknown_key(key: str, valid: Iterable[str]) -> str:
    """``unknown key; did you mean epsilon?`` (the closest valid name), else the valid names."""
    names = sorted(set(valid))
    close = difflib.get_close_matches(key, names, n=1)
    return f"unknown key; did you mean {close[0]}?" if close else f"unknown key; expected one of {', '.join(names)}"


_TYPE_NAMES = {"float_type": "a number", "int_type": "an integer", "bool_type": "true or false",
               "string_type": "a string"}


def _detail(error: Mapping[str, Any]) -> str:
    """What one pydantic error says, in this project's words (``expected …, got …``)."""
    kind, ctx, got = error["type"], error.get("ctx") or {}, show(error.get("input"))
    if kind in _TYPE_NAMES:
        return f"expected {_TYPE_NAMES[kind]}, got {got}"
    if kind == "literal_error":
        allowed = re.findall(r"'([^']*)'", ctx["expected"])
        return f"expected one of {', '.join(allowed)}, got {got}"
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        return f"expected a table, got {got}"
    if kind in ("tuple_type", "list_type", "iterable_type"):
        return f"expected an array, got {got}"
    if kind in ("too_short", "too_long"):
        expected = ctx.get("min_length") if kind == "too_short" else ctx.get("max_length")
        return f"expected {expected} values, got {ctx.get('actual_length')}"
    if kind == "missing":
        return "expected a value"
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "finite_number":
        return f"expected a finite value, got {got}"
    return f"{error['msg']}, got {got}"


def config_error(exc: ValidationError, prefix: str = "") -> ConfigError:
    """The first error of ``exc`` as one line: ``prefix.dotted.path: expected …, got …``.

    An error raised on purpose by a validator (a :class:`ConfigError`) keeps its words, and a
    :class:`~core.errors.ConstraintViolation` its class.
    """
    error = exc.errors(include_url=False)[0]
    path = join_key(prefix, dotted(error["loc"]))
    cause = (error.get("ctx") or {}).get("error")
    if isinstance(cause, ConstraintViolation):
        return ConstraintViolation(f"{path}: {cause}" if path else str(cause))
    if isinstance(cause, FieldError):
        return FieldError(join_key(path, cause.key), cause.detail)
    if isinstance(cause, ConfigError):
        return FieldError(path, str(cause))
    return FieldError(path, _detail(error))


#: Whether a configuration model is being validated already (the sections inside it are validated too).
_VALIDATING: ContextVar[bool] = ContextVar("ncs_config_validating", default=False)


@contextmanager
def _one_line_errors(prefix: str) -> Iterator[None]:
    """Turn pydantic's errors into one :class:`ConfigError`, once, at the outermost model.

    pydantic validates a nested section by calling its (overridden) ``__init__``; that inner call
    lets its error through, so that only the outermost one names the section.
    """
    if _VALIDATING.get():
        yield
        return
    token = _VALIDATING.set(True)
    try:
        yield
    except ValidationError as exc:
        raise config_error(exc, prefix) from exc
    finally:
        _VALIDATING.reset(token)


class ConfigModel(BaseModel):
    """A frozen, strict section of the configuration that refuses unknown keys.

    Construction (``Model(a=1)``, or positionally in field order as with the dataclasses these
    replace) and :meth:`model_validate` raise :class:`ConfigError`, never pydantic's own
    ``ValidationError``. :meth:`replace` is ``dataclasses.replace``: a validated copy.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True, use_attribute_docstrings=True)
    #: The key of this section in a scenario file: the errors of a section built on its own start with it.
    section: ClassVar[str] = ""

    def __init__(self, /, *args: Any, **data: Any) -> None:
        if args:
            names = list(type(self).model_fields)
            if len(args) > len(names):
                raise ConfigError(f"{type(self).__name__}: expected at most {len(names)} values, got {len(args)}")
            for name, value in zip(names, args, strict=False):
                if name in data:
                    raise ConfigError(f"{type(self).__name__}: {name} given twice")
                data[name] = value
        with _one_line_errors(self.section):
            super().__init__(**data)

    @classmethod
    def model_validate(cls, obj: Any, *args: Any, **kwargs: Any) -> Self:
        """Validate nested plain data (as read from TOML); errors are one-line :class:`ConfigError`."""
        with _one_line_errors(cls.section):
            return super().model_validate(obj, *args, **kwargs)

    @model_validator(mode="before")
    @classmethod
    def refuse_unknown_keys(cls, data: Any) -> Any:
        """Name an unknown key with the closest valid one (pydantic's extra="forbid" would not)."""
        if isinstance(data, Mapping):
            for key in data:
                if key not in cls.model_fields:
                    raise FieldError(str(key), unknown_key(str(key), cls.model_fields))
        return data

    def replace(self, **changes: Any) -> Self:
        """A validated copy with ``changes`` applied (``dataclasses.replace``)."""
        return type(self)(**{**{name: getattr(self, name) for name in type(self).model_fields}, **changes})


# -- field types -----------------------------------------------------------------------------------
def checked(test: Callable[[Any], bool], expected: str) -> AfterValidator:
    """A validator refusing values for which ``test`` is false: ``expected {expected}, got …``."""

    def validate(value: Any) -> Any:
        if not test(value):
            raise ConfigError(f"expected {expected}, got {show(value)}")
        return value

    return AfterValidator(validate)


def finite_within(minimum: float, maximum: float, expected: str) -> Any:
    """``float`` with a validator refusing what is not finite or lies outside [minimum, maximum]
    (``expected {expected}, got …``), and the JSON Schema of that range (infinite bounds left out)."""
    schema: dict[str, Any] = {"type": "number"}
    if math.isfinite(minimum):
        schema["minimum"] = minimum
    if math.isfinite(maximum):
        schema["maximum"] = maximum
    return Annotated[float, checked(lambda v: math.isfinite(v) and minimum <= v <= maximum, expected),
                     WithJsonSchema(schema)]


def array(length: int | None = None) -> BeforeValidator:
    """Marks a tuple field that TOML's arrays (lists) may fill, of ``length`` values if given."""

    def validate(value: Any) -> Any:
        if length is not None and isinstance(value, list | tuple) and len(value) != length:
            raise ConfigError(f"expected {length} values, got {len(value)}: {show(value)}")
        return tuple(value) if isinstance(value, list) else value

    return BeforeValidator(validate)


def _count(minimum: int, maximum: int | None = None) -> BeforeValidator:
    def validate(value: Any) -> Any:
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum or \
                (maximum is not None and value > maximum):
            bound = f"≥ {minimum}" if maximum is None else f"from {minimum} to {maximum}"
            raise ConfigError(f"expected an integer {bound}, got {show(value)}")
        return value

    return BeforeValidator(validate)


#: Marks a tuple field of any length that TOML's arrays may fill: ``Annotated[tuple[float, ...], Array]``.
Array = array()
Finite = Annotated[float, checked(math.isfinite, "a finite value"), WithJsonSchema({"type": "number"})]
Positive = Annotated[float, checked(lambda v: math.isfinite(v) and v > 0, "a finite value > 0"),
                     WithJsonSchema({"type": "number", "exclusiveMinimum": 0})]
NonNegative = Annotated[float, checked(lambda v: math.isfinite(v) and v >= 0, "a finite value >= 0"),
                        WithJsonSchema({"type": "number", "minimum": 0})]
Count = Annotated[int, _count(0), WithJsonSchema({"type": "integer", "minimum": 0})]
PositiveCount = Annotated[int, _count(1), WithJsonSchema({"type": "integer", "minimum": 1})]
#: A count of steps within one sample (RK4 substeps): more than a thousand only makes a run crawl.
SubstepCount = Annotated[int, _count(1, 1000), WithJsonSchema({"type": "integer", "minimum": 1, "maximum": 1000})]

