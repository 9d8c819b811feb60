"""navrl db: the store's schema (upgrade, current) and its upkeep (vacuum)."""

from __future__ import annotations

import typer

from navrl.cli.app import (
    JsonOpt,
    StoreOpt,
    _open_store,
    app,
    console,
    print_json,
    user_errors,
)

db_app = typer.Typer(
    help="The run store: create or upgrade its schema, show its version, give deleted runs' room back.",
    no_args_is_help=True,
)


@db_app.command("upgrade")
def db_upgrade(store: StoreOpt = None) -> None:
    """Give the store this navrl's schema: create its tables, or migrate them (one transaction)."""
    from navrl.store import display_url, upgrade

    with user_errors():
        before, after = upgrade(store)
    where = display_url(after.url)
    if before.state == "current":
        message = f"{where}: schema {after.revision} is current; nothing to do"
    elif before.revision is None:
        message = f"{where}: created schema {after.revision}"
    else:
        message = f"{where}: upgraded schema {before.revision} → {after.revision}"
    console.print(message, highlight=False, soft_wrap=True, markup=False)


@db_app.command("current")
def db_current(store: StoreOpt = None, as_json: JsonOpt = False) -> None:
    """Show the store's schema version and whether it needs `navrl db upgrade` (changes nothing)."""
    from navrl.store import display_url, schema_status

    with user_errors():
        status = schema_status(store)
    if as_json:
        print_json(
            {
                "store": display_url(status.url),
                "revision": status.revision,
                "head": status.head,
                "state": status.state,
            }
        )
        return
    console.print(status.describe(), highlight=False, soft_wrap=True, markup=False)


@db_app.command("vacuum")
def db_vacuum(store: StoreOpt = None) -> None:
    """Give the room of deleted runs back to the disk (SQLite rewrites the file: it needs free
    room up to the store's size while it runs)."""
    from navrl.store import display_url
    from navrl.store.urls import store_bytes

    with user_errors(), _open_store(store) as st:
        before = store_bytes(st.url)
        st.vacuum()
        after = store_bytes(st.url)
    where = display_url(st.url)
    message = (
        f"{where}: vacuumed" if before is None else f"{where}: {before / 1e6:.1f} MB → {after / 1e6:.1f} MB"
    )
    console.print(message, highlight=False, soft_wrap=True, markup=False)


app.add_typer(db_app, name="db")
