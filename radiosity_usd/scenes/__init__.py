"""The sample-scene factory: bundled scenes, rooms and shadow scenes with their analytic
answers.  It writes USD, so it sits beside io/ at the boundary; importing it registers
the radiosity_usd schemas first (USD builds its schema registry at the first stage opened)."""

from ..io.schema_registry import register as _register_schemas

_register_schemas()
