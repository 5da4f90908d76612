"""The domain: parsing streams, learning them into maps, map views and planning on them."""
