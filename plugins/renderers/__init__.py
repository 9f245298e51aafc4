"""Built-in renderer backends. Every module's ``PLUGIN_SPECS`` is registered (gsg_plugins._collect)."""

from gsg_core import hookimpl


@hookimpl
def gsg_register_renderers():
    from gsg_plugins._collect import collect

    return collect(__name__, "renderer")
