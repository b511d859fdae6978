"""The thin command-line layer: parse, build a config, call one engine function, render."""
