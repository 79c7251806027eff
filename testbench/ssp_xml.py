"""XML plumbing for the SSP reader and writer (:mod:`testbench.ssp`, :mod:`testbench.ssp_write`).

SSP 1.0 and 2.0 share their namespaces (2.0 tells itself apart by ``version="2.0"`` on the root
element), so one set of names serves both:

- ``ssd`` ``http://ssp-standard.org/SSP1/SystemStructureDescription``
- ``ssc`` ``http://ssp-standard.org/SSP1/SystemStructureCommon``
- ``ssv`` ``http://ssp-standard.org/SSP1/SystemStructureParameterValues``
- ``ssm`` ``http://ssp-standard.org/SSP1/SystemStructureParameterMapping``
- ``ssb`` ``http://ssp-standard.org/SSP1/SystemStructureSignalDictionary``

:func:`parse` reads a file with expat and refuses document type declarations (so no entity
expansion and no external entities, whatever the input), and keeps the line of each element so
that an error can say where it is: ``SystemStructure.ssd: line 12 ssd:Connection ...``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from xml.parsers import expat

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping",
    "ssb": "http://ssp-standard.org/SSP1/SystemStructureSignalDictionary",
}
_PREFIX = {uri: p for p, uri in NS.items()}
# the annotation libcosim (and the OSP tools) read the master's step from
OSP_TYPE = "com.opensimulationplatform"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
# this project's own annotation: the master algorithm, which SSP has no place for
TB_TYPE = "testbench.run"
TB_NS = "urn:testbench:ssp"


class XmlError(ValueError):
    """Not well-formed XML, or a construct this reader refuses; ``line`` where it was found."""

    def __init__(self, message: str, line: int | None = None):
        self.line = line
        super().__init__(message)


class Document:
    """A parsed file: its root element and the line each element starts on."""

    def __init__(self, root: ET.Element, lines: dict[int, int]):
        self.root = root
        self._lines = lines

    def line(self, el: ET.Element) -> int | None:
        return self._lines.get(id(el))

    def where(self, el: ET.Element, detail: str = "") -> str:
        """``line 12 ssd:Connection (startElement='a')``: the field of a Problem."""
        line = self.line(el)
        text = f"line {line} {qname(el.tag)}" if line else qname(el.tag)
        return f"{text} ({detail})" if detail else text


def tag(prefix: str, local: str) -> str:
    """The ElementTree tag of ``prefix:local``."""
    return f"{{{NS[prefix]}}}{local}"


def qname(t: str) -> str:
    """``{uri}Local`` back to ``ssd:Local`` (or ``{uri}Local`` for a foreign namespace)."""
    if t.startswith("{"):
        uri, _, local = t[1:].partition("}")
        p = _PREFIX.get(uri)
        return f"{p}:{local}" if p else t
    return t


def split(t: str) -> tuple[str | None, str]:
    """(prefix or None for a foreign namespace, local name)."""
    if t.startswith("{"):
        uri, _, local = t[1:].partition("}")
        return _PREFIX.get(uri), local
    return "", t  # no namespace at all


def parse(data: bytes) -> Document:
    """Parse ``data`` (the bytes of one file) into a :class:`Document`; raises :class:`XmlError`."""
    builder = ET.TreeBuilder()
    lines: dict[int, int] = {}
    p = expat.ParserCreate(namespace_separator="}")

    def start(name, attrs):
        t = "{" + name if "}" in name else name
        el = builder.start(t, {(("{" + k) if "}" in k else k): v for k, v in attrs.items()})
        lines[id(el)] = p.CurrentLineNumber

    def doctype(*_):
        raise XmlError("a document type declaration (<!DOCTYPE>): SSP files have none, and "
                       "this reader expands no entities", p.CurrentLineNumber)

    p.StartElementHandler = start
    p.EndElementHandler = lambda name: builder.end("{" + name if "}" in name else name)
    p.CharacterDataHandler = builder.data
    p.StartDoctypeDeclHandler = doctype
    p.EntityDeclHandler = doctype
    try:
        p.Parse(data, True)
    except expat.ExpatError as e:
        raise XmlError(f"malformed XML ({expat.errors.messages[e.code]})", e.lineno) from None
    return Document(builder.close(), lines)


def indent_xml(root: ET.Element) -> bytes:
    """Serialise ``root`` as UTF-8 with an XML declaration, indented for people to read."""
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"
