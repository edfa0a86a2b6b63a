"""The web page's static files (index.html, app.js, app.css), served by :mod:`api.routers.ui`."""
