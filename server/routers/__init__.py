"""One router per resource; pages.py holds the HTML pages."""
