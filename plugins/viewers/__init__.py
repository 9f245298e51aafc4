"""Built-in viewers. Every module's ``PLUGIN_SPECS`` is registered (gsg_plugins._collect)."""

from gsg_core import hookimpl


@hookimpl
def gsg_register_viewers():
    from gsg_plugins._collect import collect

    return collect(__name__, "viewer")
