"""In-process harnesses and benchmark scripts that join several roles."""
