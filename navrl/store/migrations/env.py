"""Alembic environment for navrl's store, run programmatically (no alembic.ini).

navrl calls it through :func:`navrl.store.schema.upgrade`, which passes an open connection
inside a transaction that holds the write lock (``config.attributes["connection"]``). A
developer adding a revision passes a URL instead, for example::

    from alembic import command
    from navrl.store.schema import alembic_config
    command.upgrade(alembic_config(url="sqlite:///dev.db"), "head")
    command.revision(alembic_config(url="sqlite:///dev.db"), "add a column", autogenerate=True)

Offline mode (``sql=True``) renders the migrations as SQL for the URL's dialect.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy.engine import Connection

from navrl.store.engine import _create_engine
from navrl.store.models import Base

config = context.config
OPTIONS = {
    "target_metadata": Base.metadata,
    # SQLite alters tables by rebuilding them; autogenerate writes batch operations for that.
    "render_as_batch": True,
    "compare_type": True,
}


def run(connection: Connection) -> None:
    context.configure(connection=connection, **OPTIONS)
    with context.begin_transaction():
        context.run_migrations()


if context.is_offline_mode():
    context.configure(url=config.get_main_option("sqlalchemy.url"), literal_binds=True, **OPTIONS)
    with context.begin_transaction():
        context.run_migrations()
elif (connection := config.attributes.get("connection")) is not None:
    run(connection)
else:
    engine = _create_engine(config.get_main_option("sqlalchemy.url"), busy_timeout_s=30.0, foreign_keys=False)
    try:
        with engine.begin() as connection:
            run(connection)
    finally:
        engine.dispose()
