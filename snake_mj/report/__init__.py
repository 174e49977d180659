"""The report: figures (plotting), Markdown/HTML (document) and the main job (build)."""
