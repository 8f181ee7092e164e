"""The moving.ai benchmark maps that ship with the package (see README.md and UNSEEN.md here):
``suite.maps_dir`` defaults to this folder."""
