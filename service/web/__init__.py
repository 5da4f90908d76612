"""The web page served at / (plain HTML, JavaScript and CSS: no build step)."""
