"""The compiler flags every build of the generated C is held to: strict
C99, any warning an error (gcc and clang alike)."""

STRICT_WARNINGS = ("-pedantic", "-Wall", "-Wextra", "-Werror", "-Wconversion", "-Wshadow",
                   "-Wdouble-promotion")
BASE_FLAGS = ("-std=c99", "-O2", "-fPIC", *STRICT_WARNINGS)
