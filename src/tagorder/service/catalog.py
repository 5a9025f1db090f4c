"""The server's catalogue: load a ``catalog.csv`` into the database, and the
:class:`~tagorder.model.Catalog` of the shelves a survey read."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from tagorder.model import Catalog
from tagorder.service.models import CatalogItem, Shelf, now


def import_catalog(session: Session, catalog: Catalog) -> list[Shelf]:
    """Replace the catalogue of every shelf ``catalog`` names with what it says.

    Items of other shelves that ``catalog`` now places elsewhere move with it. Returns the
    shelves touched.
    """
    touched: list[Shelf] = []
    epcs = [str(e) for e in catalog.epc]
    session.execute(delete(CatalogItem).where(CatalogItem.epc.in_(epcs)))
    for name in catalog.shelves():
        shelf = session.scalar(select(Shelf).where(Shelf.name == name))
        if shelf is None:
            shelf = Shelf(name=name)
            session.add(shelf)
            session.flush()
        else:
            session.execute(delete(CatalogItem).where(CatalogItem.shelf_id == shelf.id))
            shelf.updated_at = now()
        touched.append(shelf)
        m = catalog.shelf == name
        for e, p, lbl in zip(catalog.epc[m], catalog.position[m], catalog.label[m],
                             strict=True):
            session.add(CatalogItem(shelf_id=shelf.id, epc=str(e), position=int(p),
                                    label=str(lbl)))
    session.flush()
    return touched


def catalog_for(session: Session, epcs: Iterable[str]) -> Catalog | None:
    """The whole catalogue of every shelf holding at least one of ``epcs``; None when the
    server knows none of them."""
    epcs = list(epcs)
    shelf_ids: set[int] = set()
    for i in range(0, len(epcs), 500):
        shelf_ids.update(session.scalars(select(CatalogItem.shelf_id).where(
            CatalogItem.epc.in_(epcs[i:i + 500]))).all())
    if not shelf_ids:
        return None
    rows = session.execute(
        select(CatalogItem.epc, Shelf.name, CatalogItem.position, CatalogItem.label)
        .join(Shelf, Shelf.id == CatalogItem.shelf_id)
        .where(CatalogItem.shelf_id.in_(shelf_ids))
        .order_by(Shelf.name, CatalogItem.position)).all()
    return Catalog(epc=np.array([r[0] for r in rows], dtype=str),
                   shelf=np.array([r[1] for r in rows], dtype=str),
                   position=np.array([r[2] for r in rows], dtype=np.int64),
                   label=np.array([r[3] for r in rows], dtype=str))
