#pragma once
// `magrigctl fit`: fit a CSV of samples offline, without the daemon.
#include <iosfwd>
#include <optional>
#include <string>
#include <vector>

namespace magrig::cli {

struct FitArgs {
  std::string method = "ellipsoid";
  std::optional<double> reference_field_nT;
  std::optional<double> resolution_nT;  // the instrument's count, for the quantisation check
  bool json = false;
  std::optional<std::string> session;   // without_iron / with_iron
  std::vector<std::string> selections;  // COLUMN=VALUE row filters
  std::string file;
};

// Exit status: 0 fitted, 2 usage or input error, 3 the data cannot be fitted. On error one line
// goes to `err` and nothing to `out`.
int run_fit(const FitArgs& args, std::ostream& out, std::ostream& err);

}  // namespace magrig::cli
