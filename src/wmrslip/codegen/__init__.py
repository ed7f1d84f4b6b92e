"""Code generation: the design's step expressions printed as C99 (double and
float), rendered through Jinja2 templates into `generated/`."""
