"""Built-in frame sources. Every module's ``PLUGIN_SPECS`` is registered (see gsg_plugins._collect)."""

from gsg_core import hookimpl


@hookimpl
def gsg_register_sources():
    from gsg_plugins._collect import collect

    return collect(__name__, "source")
