"""Built-in perception plugins: detectors, segmenters and embedders.

Every module's ``PLUGIN_SPECS`` is registered (see gsg_plugins._collect).
"""

from gsg_core import hookimpl


@hookimpl
def gsg_register_detectors():
    from gsg_plugins._collect import collect

    return collect(__name__, "detector")


@hookimpl
def gsg_register_segmenters():
    from gsg_plugins._collect import collect

    return collect(__name__, "segmenter")


@hookimpl
def gsg_register_embedders():
    from gsg_plugins._collect import collect

    return collect(__name__, "embedder")
