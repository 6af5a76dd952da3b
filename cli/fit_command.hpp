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
  std::optional<double> site_field_nT;  // the site's total field, for the sanity bound
  std::optional<double> reach_deg;      // the rig's pitch and roll reach, for "poorly determined"
  double inclination_deg = 57.4;        // the site's, with reach_deg
  bool json = false;
  std::optional<std::string> session;   // without_iron / with_iron
  std::vector<std::string> selections;  // COLUMN=VALUE row filters
  std::optional<std::string> sensor;    // the `sensor` column's rows of one (EXPORT's CSV)
  std::string file;
};

// Exit status: 0 fitted, 2 usage or input error, 3 the data cannot be fitted, 4 fitted and
// printed but not usable (a sanity bound failed; each reason a line on `err`). On errors 2 and 3
// one line goes to `err` and nothing to `out`.
int run_fit(const FitArgs& args, std::ostream& out, std::ostream& err);

}  // namespace magrig::cli
