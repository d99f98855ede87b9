"""Command-line options from settings dataclasses, so that a setting is written in one place.

:func:`option_from` adds the option of one field of a settings instance: its default is the instance's value,
its help is the first sentence of the field's attribute docstring (the string literal right after the field in
the class body) followed by "(default X)", and its type is the converter given, else the field's own (int,
float, str; a bool field is a switch). A field without a docstring is refused when the parser is built, so no
option is ever without help.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import re
import textwrap
from collections.abc import Callable
from typing import Any

_FROM_FIELD = object()  # option_from's default: the settings instance's value
_SIMPLE = {"int": int, "float": float, "str": str, "bool": bool}
_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")  # :mod:`nfarm.rules.tune` -> nfarm.rules.tune
_LITERAL = re.compile(r"``([^`]+)``")  # ``demo_seed`` -> demo_seed
_SENTENCE_END = re.compile(r"(?<![.\s])\.(?=\s|$)")  # a full stop: not one of "..", not "a.b"


class UndocumentedSetting(TypeError):
    """A settings field given an option has no docstring (a mistake in nfarm, found when the parser is built)."""


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a class and its bases, by field name, read once from the source with ``ast``
    (nothing is run); a subclass's docstring wins over its base's."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if klass is object:
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):  # a class made at run time, or a built-in one: no source
            continue
        body = next(node for node in ast.parse(source).body if isinstance(node, ast.ClassDef)).body
        for node, after in zip(body, body[1:], strict=False):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                docs[node.target.id] = inspect.cleandoc(after.value.value)
    return docs


def help_text(doc: str) -> str:
    """A docstring as an option's help: its first sentence, without reST markup or the full stop, starting in
    lower case unless its first word is a name (``DAgger``, ``ANFIS``)."""
    paragraph = " ".join(doc.split("\n\n")[0].split())
    paragraph = _LITERAL.sub(r"\1", _ROLE.sub(r"\1", paragraph))
    end = _SENTENCE_END.search(paragraph)
    sentence = paragraph[: end.start()] if end else paragraph
    first = sentence.split(" ", 1)[0]
    if first[:1].isupper() and first[1:] == first[1:].lower():
        sentence = sentence[0].lower() + sentence[1:]
    return sentence


def field_help(cls: type, name: str, parser: argparse.ArgumentParser | argparse._ArgumentGroup | None = None) -> str:
    """The help of field ``name`` of ``cls``: :func:`help_text` of its docstring, where a ``field`` it names is
    ``--field`` if ``parser`` has that option; refused where the field has no docstring."""
    doc = field_docs(cls).get(name, "").strip()
    if not doc:
        raise UndocumentedSetting(
            f"{cls.__module__}.{cls.__qualname__}.{name} has no docstring: write one right under the field"
            " (its first sentence is the help of its command-line option)"
        )
    if parser is not None:
        flags = parser._option_string_actions

        def as_flag(literal: re.Match) -> str:
            flag = "--" + literal[1].replace("_", "-")
            return flag if flag in flags else literal[0]

        doc = _LITERAL.sub(as_flag, doc)
    return help_text(doc)


def shown(value: Any) -> str:
    """A default as an option's help shows it."""
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (tuple, list)):
        return ",".join(str(v) for v in value)
    return str(value)


def option_from(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    settings: Any,
    name: str,
    flag: str | None = None,
    *,
    type: Callable[[str], Any] | None = None,  # noqa: A002 (argparse's own word)
    note: str = "",
    default: Any = _FROM_FIELD,
    show: Any = None,
    **kwargs: Any,
) -> argparse.Action:
    """Add the option of field ``name`` of the dataclass instance ``settings`` (``--name-with-dashes`` unless
    ``flag`` is given): help from the field's docstring, "(default X)" or "(default X; NOTE)" after it.

    The default is the instance's value, unless ``default`` is given: a command that fills it in later passes
    None, and ``show`` (what the help says instead). ``type`` is a converter (those that check a range give
    one-line errors); without one, an int, float or str field converts as such, and a bool field is a switch
    (``store_true`` from False; ``--x/--no-x`` otherwise), whose help says its default only through ``show``.
    """
    cls = settings.__class__
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if name not in fields:
        raise TypeError(f"{cls.__qualname__} has no field {name!r}")
    text = field_help(cls, name, parser)
    value = getattr(settings, name) if default is _FROM_FIELD else default
    flag = flag or "--" + name.replace("_", "-")
    kind = fields[name].type
    kind = _SIMPLE.get(kind, kind) if isinstance(kind, str) else kind
    if type is None and "action" not in kwargs:
        if kind is bool:
            kwargs["action"] = "store_true" if value is False else argparse.BooleanOptionalAction
        elif kind in (int, float, str):
            type = kind
        elif "choices" not in kwargs:
            raise TypeError(f"{cls.__qualname__}.{name} is no int, float, str or bool: give option_from a type")
    if type is not None:
        kwargs["type"] = type
    if kwargs.get("action") in ("store_true", "store_false") and show is None:
        help_ = f"{text} ({note})" if note else text  # a switch: its default is to be off
    else:
        help_ = with_default(text, value if show is None else show, note)
    return parser.add_argument(flag, default=value, help=help_.replace("%", "%%"), **kwargs)


def with_default(text: str, value: Any, note: str = "") -> str:
    """An option's help ending with its default: "TEXT (default VALUE)" or "TEXT (default VALUE; NOTE)"."""
    return f"{text} (default {shown(value)}{f'; {note}' if note else ''})"
