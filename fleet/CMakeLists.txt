# The fleet's PostgreSQL: libpq (Debian's libpq-dev, the server's own client library).
find_package(PostgreSQL REQUIRED)
add_library(magrig_fleet pg.cpp schema.cpp replicate.cpp queries.cpp)
target_link_libraries(magrig_fleet PUBLIC magrig_protocol PostgreSQL::PostgreSQL)
