"""THE reader of delimited text, which every format uses:

* :func:`read_text` decodes a file (UTF-8, optionally a legacy code page),
  naming the line and column of a byte that is not text;
* :class:`TextFile` splits it into lines and fields with the csv module's
  quoting (a quoted value may hold the separator, ``""`` is a quote) and
  checks it: a quote that is not closed on its line (a value may not span
  lines, so a stray ``"`` can never swallow the rows after it), text after a
  closing quote and a quote inside an unquoted value are errors with the
  line and column; typed cells (numbers finite, whole numbers, positive
  values) name the line and the column;
* :class:`Table` is a TextFile with a header row: no duplicate column, the
  required columns present (a file separated by ``;`` or tabs is named as
  such), every row as long as the header.
"""
from __future__ import annotations

import csv
import errno
import math
import os
import re
import stat
import unicodedata

from ..project import ProjectError

__all__ = ["ProjectError", "TextFile", "Table", "read_text", "split_lines"]

#: the encodings of the solver's own files
UTF8 = ("utf-8",)
#: PhotoModeler and other Windows programs write "ANSI" text
UTF8_OR_ANSI = ("utf-8", "cp1252")
#: separators that are recognised and named when a comma-separated file uses them
OTHER_SEPARATORS = {";": "semicolons", "\t": "tabs", "|": "vertical bars"}


# -- the text of a file -------------------------------------------------------------------------
def file_kind(path) -> str:
    """What is at ``path``: "file" (a regular file, or a link to one), "missing"
    (nothing, not even a link), or the reason it cannot be read as a file ("a
    folder", "a link to nothing", "a link that points back to itself", "a
    device or pipe"): a table that is not a regular file must be refused, never
    taken for a missing optional table or read forever."""
    path = os.fspath(path)
    try:
        st = os.stat(path)
    except OSError as e:
        if not os.path.lexists(path):
            return "missing"
        if e.errno == errno.ELOOP:
            return "a link that points back to itself (a loop of symbolic links)"
        if os.path.islink(path):
            return f"a link to nothing ({os.readlink(path)} does not exist)"
        return f"not accessible ({e.strerror})"
    if stat.S_ISDIR(st.st_mode):
        return "a folder, not a file"
    if not stat.S_ISREG(st.st_mode):
        return "a device or a pipe, not a file"
    return "file"


def read_bytes(path) -> bytes:
    """The bytes of a regular file, or a ProjectError that names it."""
    path = os.fspath(path)
    kind = file_kind(path)
    if kind == "missing":
        raise ProjectError(f"{path}: file not found")
    if kind != "file":
        raise ProjectError(f"{path}: is {kind}")
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as e:
        raise ProjectError(f"{os.path.basename(path)}: cannot be read ({e.strerror})") from None
    except MemoryError:
        raise ProjectError(f"{os.path.basename(path)}: too large to be read into memory") from None


def _position(raw: bytes, offset: int) -> tuple:
    """(line, column) of a byte offset, both from 1; the column counts characters."""
    line_start = raw.rfind(b"\n", 0, offset) + 1
    line = raw.count(b"\n", 0, offset) + 1
    col = len(raw[line_start:offset].decode("utf-8", errors="replace")) + 1
    return line, col


def decode(raw: bytes, name: str, encodings=UTF8) -> str:
    """Text from bytes: the first encoding that decodes the whole file.  A file
    that decodes with none is reported at the first offending byte (of the
    first encoding), with its line and column; NUL bytes mean binary data."""
    while raw.startswith(b"\xef\xbb\xbf"):  # a byte-order mark (twice from a tool that added another)
        raw = raw[3:]
    first = None
    for enc in encodings:
        try:
            text = raw.decode(enc)
            break
        except UnicodeDecodeError as e:
            first = first or e
    else:
        line, col = _position(raw, first.start)
        bad = raw[first.start:first.start + 1]
        raise ProjectError(f"{name}, line {line}, column {col}: byte 0x{bad.hex()} is not {first.encoding.upper()}"
                           f" text; save the file as UTF-8") from None
    nul = text.find("\x00")
    if nul >= 0:
        line, col = _position(raw, raw.find(b"\x00"))
        raise ProjectError(f"{name}, line {line}, column {col}: not a text file (binary data)")
    return text


def read_text(path, encodings=UTF8) -> str:
    """The text of a file (lines as an editor counts them: see split_lines)."""
    path = os.fspath(path)
    return "\n".join(split_lines(decode(read_bytes(path), os.path.basename(path), encodings)))


#: a line break: ``\\n``, ``\\r\\n``, PhotoModeler's ``\\r\\r\\n``, or a lone ``\\r``
_LINE_BREAK = re.compile(r"\r*\n|\r")
#: white space (what str.strip removes)
_SPACE = re.compile(r"\s")


def split_lines(text: str) -> list:
    """Lines as an editor counts them: ``\\n``, ``\\r\\n`` and PhotoModeler's
    ``\\r\\r\\n`` end one line each (``str.splitlines`` would count the last as
    two), a lone ``\\r`` (old Mac files) ends a line too, also in a file whose
    other lines end otherwise (a table pasted together from two sources)."""
    if "\r" not in text:
        return text.split("\n")
    return _LINE_BREAK.split(text)


# -- delimited lines --------------------------------------------------------------------------------
def _colname(j: int, column: str) -> str:
    return f"{j + 1} ({column})" if column else str(j + 1)


def _quote_problem(line: str, sep: str) -> tuple:
    """(character column from 1, what is wrong) of the first quoting error of
    a line the csv module refused, or (0, "") when there is none."""
    i, n = 0, len(line)
    while i <= n:
        j = i
        while j < n and line[j] == " ":  # skipinitialspace
            j += 1
        if j < n and line[j] == '"':
            start = j
            j += 1
            while True:
                k = line.find('"', j)
                if k < 0:
                    return start + 1, "this quote is not closed on its line (a value may not span lines)"
                if k + 1 < n and line[k + 1] == '"':
                    j = k + 2
                    continue
                j = k + 1
                break
            if j < n and line[j] != sep:
                return j + 1, f"text after the closing quote of the value that starts in column {start + 1}"
        k = line.find(sep, j)
        field = line[j:k if k >= 0 else n]
        q = field.find('"')
        if q >= 0:
            return j + q + 1, "a quote inside a value that is not quoted"
        if k < 0:
            return 0, ""
        i = k + 1
    return 0, ""


class TextFile:
    """A delimited text file, read as (line number, fields) with typed access
    whose errors name the file, line and column.

    comment: lines whose first non-blank text starts with it are skipped
    ("" = none).  sep: the field separator (None: runs of white space).
    encodings: tried in turn (see :func:`decode`).
    """

    def __init__(self, path, text: str | None = None, comment: str = "#", sep: str | None = ",",
                 encodings=UTF8):
        self.path = os.fspath(path)
        self.name = os.path.basename(self.path)
        if text is None:
            raw = read_bytes(self.path)
            text = decode(raw, self.name, encodings)
        lines = split_lines(text)
        #: the last line ended with a line break (a file cut mid-line does not)
        self.complete = lines[-1] == "" if lines else True
        if lines and lines[-1] == "":
            lines = lines[:-1]
        self.lines = [(i + 1, ln) for i, ln in enumerate(lines)]
        self.comment = comment
        self.sep = sep
        if not any(ln.strip() for _, ln in self.lines):
            raise ProjectError(f"{self.name}: the file is empty")

    def data_lines(self):
        """Non-blank, non-comment lines."""
        for no, ln in self.lines:
            s = ln.strip()
            if s and not (self.comment and s.startswith(self.comment)):
                yield no, ln

    def split(self, no: int, line: str) -> list:
        """The fields of a line, stripped of white space, quotes resolved."""
        sep = self.sep
        if sep is None:
            return line.split()
        if '"' not in line:
            return line.split(sep) if _SPACE.search(line) is None else [f.strip() for f in line.split(sep)]
        try:
            fields = next(csv.reader([line], delimiter=sep, skipinitialspace=True, strict=True))
        except csv.Error as e:
            col, why = _quote_problem(line, sep)
            raise ProjectError(f"{self.name}, line {no}" + (f", column {col}: {why}" if col else f": {e}")) from None
        col, why = _quote_problem(line, sep)
        if col:  # a quote the csv module takes literally
            raise ProjectError(f"{self.name}, line {no}, column {col}: {why}")
        return [f.strip() for f in fields]

    def separator_hint(self, line: str) -> str:
        """' (the file is separated by semicolons ...)' when a line that should
        hold several comma-separated values uses another separator."""
        if self.sep != "," or "," in line:
            return ""
        for s, what in OTHER_SEPARATORS.items():
            if s in line:
                return (f" (the values are separated by {what}, not commas: save the file as comma-separated"
                        " values with a decimal point)")
        return ""

    def end_check(self, what: str) -> None:
        """A file that always ends its lines but whose last line has no line
        break was cut off (an interrupted copy, a full disk)."""
        if not self.complete:
            no = self.lines[-1][0]
            raise ProjectError(f"{self.name}, line {no}: the file ends in the middle of this line (no line break"
                               f" after it); {what} always end their lines, so the file looks truncated (if it"
                               " is complete, end its last line)")

    # -- typed cells ---------------------------------------------------------
    def where(self, no: int, column) -> str:
        return f"{self.name}, line {no}, column {column}"

    def cell(self, no: int, fields: list, j: int, column: str, required: bool = True) -> str:
        if j >= len(fields) or fields[j] == "":
            if required:
                what = "the line ends before it" if j >= len(fields) else "empty"
                hint = self.separator_hint(self.sep.join(fields)) if self.sep and len(fields) == 1 else ""
                raise ProjectError(f"{self.where(no, _colname(j, column))}: a value is required ({what}){hint}")
            return ""
        return fields[j]

    def number(self, no: int, fields: list, j: int, column: str, required: bool = True,
               default: float = math.nan, positive: bool = False, nonnegative: bool = False) -> float:
        s = self.cell(no, fields, j, column, required)
        if s == "":
            return default
        try:
            v = float(s)
        except ValueError:
            hint = " (a decimal comma? use a decimal point)" if s.count(",") == 1 and \
                _is_float(s.replace(",", ".")) else ""
            raise ProjectError(f"{self.where(no, _colname(j, column))}: {s!r} is not a number{hint}") from None
        if not math.isfinite(v):
            raise ProjectError(f"{self.where(no, _colname(j, column))}: {s!r} is not a finite number")
        if positive and not v > 0:
            raise ProjectError(f"{self.where(no, _colname(j, column))}: must be positive, not {s}")
        if nonnegative and v < 0:
            raise ProjectError(f"{self.where(no, _colname(j, column))}: must not be negative ({s})")
        return v

    def integer(self, no: int, fields: list, j: int, column: str, required: bool = True, positive: bool = False):
        v = self.number(no, fields, j, column, required=required, positive=positive)
        if math.isnan(v):
            return None
        if v != int(v):
            raise ProjectError(f"{self.where(no, _colname(j, column))}: {fields[j]!r} is not a whole number")
        return int(v)


#: Unicode categories that cannot be seen in an id: control and format characters
#: (a zero-width space, a byte-order mark, a direction mark), private use, unassigned
_INVISIBLE = ("Cc", "Cf", "Co", "Cs", "Cn")


def invisible_character(s: str) -> tuple:
    """(column from 1, "U+200B ZERO WIDTH SPACE") of the first character of ``s``
    that cannot be seen (two ids that look the same would differ), or (0, "")."""
    for k, ch in enumerate(s):
        if unicodedata.category(ch) in _INVISIBLE:
            return k + 1, f"U+{ord(ch):04X} {unicodedata.name(ch, 'unnamed character')}"
    return 0, ""


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


class Table(TextFile):
    """A TextFile with a header row: columns by name, rows as long as the header.

    required: the columns that must be in the header.  find_header: a
    predicate on the lower-case fields of a line that says "this is the
    header" (PhotoModeler writes unit lines above it); default: the first data
    line.  what: how to call the table in messages.  Rows: ``self.rows``, a
    list of (line number, fields).  A row may be shorter than the header only
    by empty cells that a program left out at its end (``short_ok``) and
    longer only by empty cells.
    """

    def __init__(self, path, required=(), *, find_header=None, what: str = "", text: str | None = None,
                 comment: str = "#", encodings=UTF8, short_ok: bool = False):
        super().__init__(path, text, comment=comment, encodings=encodings)
        self.what = what or self.name
        lines = self.data_lines()
        self.header_line, header = 0, None
        for no, ln in lines:
            fields = self.split(no, ln)
            if find_header is None or find_header([f.lower() for f in fields]):
                self.header_line, header = no, fields
                break
        if header is None:
            raise ProjectError(f"{self.name}: no header row found" if find_header is None else
                               f"{self.name}: no header row starting with {required[0]!r} found; is this the"
                               f" {self.what}?")
        while len(header) > 1 and header[-1] == "":  # a trailing separator after the last column name
            header = header[:-1]
        self.header = header
        self.col = {}
        for j, h in enumerate(header):
            if h == "":
                continue
            if h in self.col:
                raise ProjectError(f"{self.name}, line {self.header_line}, column {j + 1}: the column {h!r} is"
                                   f" there twice (also column {self.col[h] + 1}); which one is meant?")
            self.col[h] = j
        missing = [c for c in required if c not in self.col]
        if missing:
            low = {h.lower(): h for h in self.col}
            near = [f"{low[c.lower()]!r} for {c!r}" for c in missing if c.lower() in low]
            hint = self.separator_hint(self.sep.join(header)) if len(header) == 1 else ""
            raise ProjectError(f"{self.name}, line {self.header_line}: missing column(s) {', '.join(missing)}"
                               + (f" in the header of the {what}" if what else "")
                               + (f" (found {', '.join(near)}: the names are case-sensitive)" if near else "")
                               + hint)
        n = len(header)
        self.rows = []
        for no, ln in lines:
            fields = self.split(no, ln)
            if len(fields) > n and any(fields[n:]):
                raise ProjectError(f"{self.name}, line {no}, column {n + 1}: {len(fields)} values, but the header"
                                   f" (line {self.header_line}) has {n} columns; one value per column"
                                   + ("" if '"' in ln else " (a separator inside a value must be quoted)"))
            if len(fields) < n and not short_ok:
                j = len(fields)
                raise ProjectError(f"{self.name}, line {no}, column {j + 1} ({header[j] or j + 1}): the line ends"
                                   f" after {j} values, but the header (line {self.header_line}) has {n} columns")
            self.rows.append((no, fields))

    def identifier(self, no: int, fields: list, column: str) -> str:
        """A required id: not empty, and without characters that cannot be seen
        (an id with a zero-width space would silently be another point)."""
        s = self.text(no, fields, column, required=True)
        if s.isprintable():
            return s
        k, what = invisible_character(s)
        if k:
            raise ProjectError(f"{self.where_column(no, column)}: the id {s!r} holds an invisible character"
                               f" ({what}, character {k} of the id); type the id again")
        return s

    def has(self, column: str) -> bool:
        return column in self.col

    def text(self, no: int, fields: list, column: str, required: bool = False, default: str = "") -> str:
        j = self.col.get(column)
        if j is None:
            return default
        s = self.cell(no, fields, j, column, required)
        return s if s != "" else default

    def number(self, no: int, fields: list, column, *args, default: float = math.nan, required: bool = False,
               positive: bool = False, nonnegative: bool = False) -> float:
        if args:  # the positional form of TextFile: (j, column name)
            return super().number(no, fields, column, args[0], *args[1:], default=default, required=required,
                                  positive=positive, nonnegative=nonnegative)
        j = self.col.get(column)
        if j is None:
            if required:
                raise ProjectError(f"{self.name}, line {self.header_line}: missing column {column}")
            return default
        return super().number(no, fields, j, column, required=required, default=default, positive=positive,
                              nonnegative=nonnegative)

    def where_column(self, no: int, column: str) -> str:
        j = self.col.get(column)
        return self.where(no, _colname(j, column) if j is not None else column)
