"""Open a material query: a mesh file or a corpus shape, analysed and turned into a session.

Shared by the command line (``vizcraft materials assign|suggest``) and the web app, so both
read a query the same way and report the same notes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..corpus.library import LIBRARY_PREFIX, is_library_name, library_index
from ..corpus.store import Corpus, ShapeNotFoundError, resolve_shape
from ..geometry.io import ShapeFileError
from .memex import (
    MaterialMemex,
    MemexError,
    ObjectRecord,
    database_view,
    describe_analysis,
)
from .novelty import Novelty, object_novelty
from .session import MaterialSession


class QueryError(ValueError):
    """A query that cannot be opened; the message names the file or shape and the reason."""


@dataclass
class Query:
    """An opened query.

    record : the query's descriptors and contact graph
    analysis : its ShapeAnalysis (parts in record order)
    own : the memex object index of the query when it is itself a corpus shape, else None
    name : the query as given (file path or shape name), for messages
    notes : warnings worth showing the user (analysis warnings, no context, ...)
    novelty : how unlike the database the query is (set by :func:`query_session`)
    """
    name: str
    record: ObjectRecord
    analysis: object
    own: int | None
    notes: list[str] = field(default_factory=list)
    novelty: Novelty | None = None


def open_query(query: str | Path, corpus_dir: Path | None, memex: MaterialMemex) -> Query:
    """Analyse ``query`` (a mesh file, whose materials are ignored, or a corpus shape name;
    ``corpus_dir`` None, as with the built-in memex: a mesh file or a library model).

    A corpus shape, given by name or by its source file, is marked as ``own`` so that it is
    left out of its own database.
    """
    query = str(query)
    corpus = Corpus(corpus_dir) if corpus_dir is not None else None
    try:
        analysis, from_corpus = resolve_shape(query, corpus, names=memex.object_names, file_first=True)
    except ShapeNotFoundError as exc:
        raise QueryError(str(exc)) from None
    except (ShapeFileError, ValueError) as exc:
        raise QueryError(f"{query}: {exc}") from exc
    own = memex.object_index(query) if from_corpus else None
    if not from_corpus and corpus is not None:
        resolved = Path(query).resolve()
        for e in corpus.entries():
            if e.name in memex.object_names and Path(e.source).resolve() == resolved:
                own = memex.object_index(e.name)
                break
    if own is None and is_library_name(query):
        # a library model is one of the built-in memex's objects: leave it out like a corpus shape
        source = library_index()[query[len(LIBRARY_PREFIX):]]["source"]
        own = memex.object_index(source) if source in memex.object_names else None
    return Query(query, describe_analysis(analysis, memex.settings.resolution), analysis, own, list(analysis.warnings))


def query_session(q: Query, memex: MaterialMemex, **kwargs) -> MaterialSession:
    """A :class:`MaterialSession` for the opened query against the memex (less the query itself).

    Sets ``q.novelty`` and adds to ``q.notes`` what the user should know about the result (own
    shape left out, a single part, no contacts, a query unlike every database object).
    Raises :class:`QueryError` when the database is unusable.
    """
    try:
        db = database_view(memex, exclude=[] if q.own is None else [q.own])
    except MemexError as exc:
        raise QueryError(str(exc)) from exc
    session = MaterialSession.from_record(q.record, db, **kwargs)
    q.novelty = object_novelty(memex, q.record.object_descriptor, db.objects)
    if q.novelty is not None and q.novelty.novel:
        q.notes.append(q.novelty.note(q.name))
    if q.own is not None:
        q.notes.append(f"{q.name}: a corpus shape; it was left out of the database (its own materials are not used)")
    if len(q.record.part_names) == 1:
        q.notes.append(f"{q.name}: a single part: no context; the suggestion comes from similar database parts alone")
    elif not session.factors.graph.is_contact.any():
        q.notes.append(f"{q.name}: no parts in contact at {memex.settings.contact_fraction * 100:g} % of the object "
                       "size; only shape similarity links parts (try --contact 0.1)")
    return session
