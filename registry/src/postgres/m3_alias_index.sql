-- Registry schema 3 (as ../sqlite/m3_alias_index.sql): "which aliases point at this version"
-- (every resolve asks) by index, not a scan of every model's aliases.
CREATE INDEX aliases_by_version ON aliases(version_id);
