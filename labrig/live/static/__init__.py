"""The live view's page (package data: ``index.html``, ``live.js``)."""
