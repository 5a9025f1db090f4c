"""Preloaded by the workers' fork server (:func:`tagorder._forkserver.worker_context`):
importing it runs :func:`.warm.warm_up` once, in the server."""

from tagorder.pipeline.warm import warm_up

WARMED = warm_up()
