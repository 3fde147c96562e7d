"""Host tools: what a lab PC runs against a controller over a serial link (deploy, conformance), emulated or real."""
