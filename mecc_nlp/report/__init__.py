"""Text and Markdown reports, JSON helpers, figures (matplotlib imported lazily)."""
