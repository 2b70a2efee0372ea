"""Generated schema files of radiosity_usd (data only, no code).

``plugInfo.json`` and ``generatedSchema.usda`` here are generated from
``schemas/schema.usda`` at the repository root by::

    python -m pxr.Usd.usdGenSchema schemas/schema.usda radiosity_usd/schemas

(``plugInfo.json``'s ``Root`` / ``ResourcePath`` were set to ``"."`` once by
hand; the generator keeps them).  They are registered by
:func:`radiosity_usd.io.schema_registry.register`.
"""
