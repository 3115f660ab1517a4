"""Moved: the CLIP text encoder is :mod:`mamihoi.data.text_encoder` (the data pipeline embeds the sentences)."""

raise ImportError("mamihoi.models.text_encoder moved to mamihoi.data.text_encoder: "
                  "use `from mamihoi.data.text_encoder import CLIPTextEncoder`")
