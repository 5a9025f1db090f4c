"""The backend service: catalogue, surveys, misplaced-item alerts, API tokens and a
dashboard, a thin shell over :mod:`tagorder.pipeline` (see :func:`create_app`)."""

from tagorder.service.settings import Settings


def create_app(settings: Settings | None = None, **kw):  # noqa: ANN201 - FastAPI is imported lazily
    """See :func:`tagorder.service.app.create_app` (``clock=``: the service's time)."""
    from tagorder.service.app import create_app as _create

    return _create(settings, **kw)


__all__ = ["Settings", "create_app"]
