"""Built-in gsg plugins (installed as ``gsg_plugins``). Each subpackage is one ``gsg`` entry point."""
