"""Every public name of the Python API has a numpydoc docstring documenting its parameters and what it returns.

In the style of python-control's ``control/tests/docstrings_test.py``: for each public function (and each public
method of a public class) the names of :func:`inspect.signature` must each appear as an entry of the docstring's
``Parameters`` section (``name : type`` or ``name``; ``a, b : type`` documents both), and a function that returns
something (its return annotation is not ``None``) must have a ``Returns`` section. A dataclass documents its fields
in ``Attributes`` (or ``Parameters``), another class its constructor's parameters in ``Parameters`` (of the class
or of ``__init__``); properties need a docstring. The names are those of ``hybridcert.__all__`` (resolved
lazily), of ``hybridcert.api.__all__``, and the result types the array-level functions return.
"""

from __future__ import annotations

import dataclasses
import inspect
import re

import pytest

import hybridcert
from hybridcert import api

SECTION = re.compile(r"^(?P<title>[A-Z][A-Za-z ]+)\n-{3,}$", re.MULTILINE)
ENTRY = re.compile(r"^(?P<names>\*{0,2}\w+(?:, \*{0,2}\w+)*)(?: : .*)?$")

RESULT_TYPES = {
    "DwellTimeCertificate": "hybridcert.certificates.bounds",
    "DecayDesign": "hybridcert.synthesis.lmi",
    "LmiOptions": "hybridcert.synthesis.lmi",
}
"""Types returned or taken by the array-level functions, documented with them."""

def sections(doc: str) -> dict[str, str]:
    """The numpydoc sections of a cleaned docstring, by title (the summary is not a section)."""
    marks = list(SECTION.finditer(doc))
    out = {}
    for k, m in enumerate(marks):
        end = marks[k + 1].start() if k + 1 < len(marks) else len(doc)
        out[m.group("title")] = doc[m.end():end]
    return out


def documented_names(section: str) -> set[str]:
    """The entry names of a Parameters/Attributes/Returns section (unindented lines)."""
    names: set[str] = set()
    for line in section.splitlines():
        if not line or line[0].isspace():
            continue
        m = ENTRY.match(line.strip())
        if m:
            names.update(n.lstrip("*") for n in m.group("names").split(", "))
    return names


def function_problems(name: str, fn, *, skip_first: bool = False) -> list[str]:
    doc = inspect.getdoc(fn)
    if not doc:
        return [f"{name}: no docstring"]
    found = sections(doc)
    params = list(inspect.signature(fn).parameters.values())
    if skip_first:
        params = params[1:]
    problems = []
    listed = documented_names(found.get("Parameters", ""))
    for p in params:
        if p.name not in listed:
            problems.append(f"{name}: parameter '{p.name}' is not in a Parameters section")
    annotation = inspect.signature(fn).return_annotation
    if annotation not in (None, "None", inspect.Signature.empty) and "Returns" not in found:
        problems.append(f"{name}: returns {annotation} but has no Returns section")
    return problems


def class_problems(name: str, cls: type) -> list[str]:
    doc = inspect.getdoc(cls)
    if not doc or cls.__doc__ is None:
        return [f"{name}: no docstring"]
    problems = []
    found = sections(doc)
    if dataclasses.is_dataclass(cls):
        listed = documented_names(found.get("Attributes", "")) | documented_names(found.get("Parameters", ""))
        problems += [f"{name}: field '{f.name}' is not documented" for f in dataclasses.fields(cls)
                     if f.name not in listed]
    elif not issubclass(cls, BaseException) and "__init__" in cls.__dict__:
        init = cls.__dict__["__init__"]
        listed = documented_names(found.get("Parameters", ""))
        init_doc = inspect.getdoc(init) or ""
        listed |= documented_names(sections(init_doc).get("Parameters", "")) if init.__doc__ else set()
        params = list(inspect.signature(init).parameters)[1:]
        problems += [f"{name}: constructor parameter '{p}' is not documented" for p in params if p not in listed]
    for attr, member in cls.__dict__.items():
        if attr.startswith("_"):
            continue
        if isinstance(member, property):
            if not member.__doc__:
                problems.append(f"{name}.{attr}: property without a docstring")
        elif isinstance(member, classmethod | staticmethod):
            problems += function_problems(f"{name}.{attr}", member.__func__, skip_first=isinstance(member,
                                                                                                   classmethod))
        elif inspect.isfunction(member):
            problems += function_problems(f"{name}.{attr}", member, skip_first=True)
    return problems


def public_names() -> list[tuple[str, str]]:
    """(qualified name, how to resolve it): hybridcert.__all__, hybridcert.api.__all__, the result types."""
    names = [(f"hybridcert.{n}", n) for n in hybridcert.__all__ if n != "__version__"]
    names += [(f"hybridcert.api.{n}", n) for n in api.__all__ if n not in hybridcert.__all__]
    names += [(f"{module}.{n}", n) for n, module in RESULT_TYPES.items()]
    return names


def resolve(qualified: str):
    module, _, attr = qualified.rpartition(".")
    if module == "hybridcert":
        return getattr(hybridcert, attr)  # the lazy __getattr__
    import importlib

    return getattr(importlib.import_module(module), attr)


@pytest.mark.parametrize("qualified", [q for q, _ in public_names()])
def test_numpydoc(qualified: str) -> None:
    obj = resolve(qualified)
    problems = class_problems(qualified, obj) if inspect.isclass(obj) else function_problems(qualified, obj)
    assert not problems, "\n".join(problems)


def test_the_checker_finds_an_undocumented_parameter() -> None:
    def documented(a: int, b: int) -> int:
        """Sum.

        Parameters
        ----------
        a : int
            First.

        Returns
        -------
        int
        """
        return a + b

    def silent(a: int) -> int:
        """Nothing documented."""
        return a

    assert function_problems("documented", documented) == ["documented: parameter 'b' is not in a Parameters "
                                                           "section"]
    assert len(function_problems("silent", silent)) == 2


def test_every_name_is_covered() -> None:
    """The lazy names all resolve, and each is checked once (the count the report gives)."""
    names = [q for q, _ in public_names()]
    assert len(names) == len(set(names))
    for q in names:
        assert resolve(q) is not None
