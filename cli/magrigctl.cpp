// magrigctl: the command-line client. For now the offline `fit`; the daemon commands come with
// magrigd.
#include <CLI/CLI.hpp>
#include <iostream>

#include "cli/fit_command.hpp"

int main(int argc, char** argv) {
  CLI::App app{"magrigctl — magnetometer calibration rig client"};
  app.require_subcommand(1);
  magrig::cli::FitArgs fit;
  auto* fit_cmd = app.add_subcommand("fit", "fit a CSV of samples offline (no daemon needed)");
  fit_cmd->add_option("--method", fit.method, "paper | ellipsoid | vector")->capture_default_str();
  fit_cmd->add_option("--reference-field-nT", fit.reference_field_nT,
                      "known total field; fixes the magnitude convention to `reference`");
  fit_cmd->add_flag("--json", fit.json, "print one JSON object instead of a table");
  fit_cmd->add_option("--session", fit.session, "fit only this session: without_iron | with_iron");
  fit_cmd->add_option("--select", fit.selections,
                      "keep rows whose COLUMN equals VALUE (repeatable)");
  fit_cmd->add_option("FILE.csv", fit.file, "samples")->required();
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::cerr << "magrigctl: " << e.what() << " (see magrigctl --help)\n";
    return 2;
  }
  if (*fit_cmd) return magrig::cli::run_fit(fit, std::cout, std::cerr);
  return 2;
}
