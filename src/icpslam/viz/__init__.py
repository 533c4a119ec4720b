"""Figures: registrations (`registration`), the shared matplotlib helpers (`figures`)."""
