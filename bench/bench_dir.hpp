#pragma once
// A fresh temporary directory for one benchmark run, removed afterwards (the tests' TempDir is
// named after the running test, which a benchmark has not).
#include <stdlib.h>

#include <filesystem>
#include <string>

namespace magrig::bench {

struct BenchDir {
  std::string path;
  BenchDir() {
    std::string t = (std::filesystem::temp_directory_path() / "magrig-bench-XXXXXX").string();
    path = ::mkdtemp(t.data()) ? t : std::string();
  }
  ~BenchDir() { std::filesystem::remove_all(path); }
  BenchDir(const BenchDir&) = delete;
  BenchDir& operator=(const BenchDir&) = delete;
};

}  // namespace magrig::bench
