"""The generated MAVLink code of the abs_sitl dialect (import abs_sitl.dialect.abs_sitl for it)."""
