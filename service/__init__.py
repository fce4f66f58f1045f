"""driftloc fleet service: HTTP API, database, model registry and ingest on top of ``driftloc``.

Layout (one job per module): ``settings`` (configuration), ``db`` (engine, sessions, dialect
helpers), ``models`` (ORM tables), ``schemas`` (pydantic data crossing the API boundary),
``errors`` (domain exceptions and their one mapping to RFC 9457 problem details), ``registry``
(model registration, choice and the in-memory LRU of loaded models), ``ingest`` (the one function
every gateway calls for a compass log), ``tracks`` (reading and rendering stored tracks),
``pagination`` (keyset cursors), ``app`` (the FastAPI factory), ``routers`` (thin HTTP layer),
``migrate`` (Alembic), ``sample`` (the shipped sample model), ``cli`` (``driftloc-service``).

``service`` imports ``driftloc``; ``driftloc`` never imports ``service``.
"""
