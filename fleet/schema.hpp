#pragma once
// The fleet's schema in PostgreSQL, which magrigd creates and migrates itself: versioned in
// magrig_schema; a database of a newer schema than this magrig knows is refused by name and
// left as it is. docs/fleet.md lists the tables and views.
#include "fleet/pg.hpp"

namespace magrig::fleet {

inline constexpr int kFleetSchemaVersion = 1;

// Creates what is missing, migrates an older schema in one transaction, under an advisory lock
// (three rigs starting at once migrate once). Returns the schema version now in the database.
PgResultOr<int> migrate(PgConnection& db);

// The rig id is this store's: taken for it on its first delivery; another store under the same
// rig.id (two rigs configured alike, a rig rebuilt on a fresh store) is refused, naming the
// first, so that neither's jobs replace the other's.
PgResultOr<std::monostate> claim_rig(PgConnection& db, const std::string& rig_id,
                                     const std::string& store_id, const std::string& host);

// Ends the server's other sessions of this application name (magrigd's is "magrigd RIG_ID", one
// connection at a time): connections given up on — a network gone silent, a rig killed — whose
// sessions the server still keeps, perhaps inside a delivery's transaction, holding that job's
// row locks until the server notices (hours, with the default keep-alives). Call only once the
// rig's claim holds, so another store under the same rig.id never ends this rig's session.
// Returns how many were ended.
PgResultOr<long> end_orphaned_sessions(PgConnection& db, const std::string& application_name);

}  // namespace magrig::fleet
