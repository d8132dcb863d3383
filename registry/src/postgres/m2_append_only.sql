-- Registry schema 2 (as ../sqlite/m2_append_only.sql): the audit log and the decisions become
-- append-only in the database itself, and history queries get an index. PostgreSQL's
-- triggers call a function; TRUNCATE is refused too (SQLite has no TRUNCATE).
CREATE FUNCTION registry_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    RAISE EXCEPTION '%', TG_ARGV[0];
END
$$;
CREATE TRIGGER alias_events_no_update BEFORE UPDATE ON alias_events
    FOR EACH ROW EXECUTE FUNCTION registry_append_only('alias_events is append-only');
CREATE TRIGGER alias_events_no_delete BEFORE DELETE ON alias_events
    FOR EACH ROW EXECUTE FUNCTION registry_append_only('alias_events is append-only');
CREATE TRIGGER alias_events_no_truncate BEFORE TRUNCATE ON alias_events
    FOR EACH STATEMENT EXECUTE FUNCTION registry_append_only('alias_events is append-only');
CREATE TRIGGER decisions_no_update BEFORE UPDATE ON decisions
    FOR EACH ROW EXECUTE FUNCTION registry_append_only('decisions are append-only');
CREATE TRIGGER decisions_no_delete BEFORE DELETE ON decisions
    FOR EACH ROW EXECUTE FUNCTION registry_append_only('decisions are append-only');
CREATE TRIGGER decisions_no_truncate BEFORE TRUNCATE ON decisions
    FOR EACH STATEMENT EXECUTE FUNCTION registry_append_only('decisions are append-only');
CREATE INDEX alias_events_by_alias ON alias_events(model_id, alias, seq);
