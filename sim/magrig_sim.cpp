// magrig-sim: the rig simulator. For now `generate`, which writes a simulated calibration data set
// (both sessions) as the CSV that `magrigctl fit` reads, and the truth behind it as JSON. The
// Modbus turntable and the magnetometer ports come with the drivers.
#include <CLI/CLI.hpp>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>

#include "calib/attitude.hpp"
#include "calib/pose_planning.hpp"
#include "calib/sample_csv.hpp"
#include "sim/instrument.hpp"
#include "sim/physics.hpp"
#include "sim/rig_server.hpp"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

using namespace magrig;

namespace {

nlohmann::json mat(const Mat3& m) {
  auto out = nlohmann::json::array();
  for (int r = 0; r < 3; ++r) out.push_back({m(r, 0), m(r, 1), m(r, 2)});
  return out;
}
nlohmann::json vec(const Vec3& v) {
  return {v.x(), v.y(), v.z()};
}

int generate(std::uint64_t seed, const std::string& schedule, int poses, double noise_nT,
             int readings, bool raw, const std::string& truth_file,
             const std::string& validation_file, sim::SiteField site) {
  std::mt19937_64 rng(seed);
  const Vec3 m = site.vector_lab_nT();
  std::vector<Attitude> attitudes;
  if (schedule == "paper-18")
    attitudes = paper_18_attitudes();
  else if (schedule == "paper-validation")
    attitudes = paper_validation_attitudes();
  else if (schedule == "spread")
    attitudes = spread_attitudes(poses, AttitudeLimits{60, 60}, m, seed);
  else {
    std::cerr << "magrig-sim generate: --schedule " << schedule
              << ": use spread, paper-18 or paper-validation\n";
    return 2;
  }
  const auto sensor = sim::random_sensor(rng);
  const auto iron = sim::random_iron_block(rng);
  const auto sensor_iron = sim::with_iron(sensor, iron);
  std::vector<SampleRow> rows;
  for (SessionKind s : {SessionKind::without_iron, SessionKind::with_iron}) {
    const auto& model = s == SessionKind::without_iron ? sensor : sensor_iron;
    for (size_t i = 0; i < attitudes.size(); ++i) {
      SampleRow r;
      r.session = s;
      if (raw) {  // every reading its own row, with its pose
        std::normal_distribution<double> noise(0, noise_nT);
        const Vec3 truth = sim::true_reading(model, m, attitudes[i]);
        r.observation.attitude = attitudes[i];
        r.observation.pose = static_cast<int>(i);
        for (int k = 0; k < readings; ++k) {
          r.observation.field_nT = truth + sim::draw_xyz([&] { return noise(rng); });
          rows.push_back(r);
        }
        continue;
      }
      r.observation =
          sim::measure_pose(model, m, attitudes[i], noise_nT, readings, rng, static_cast<int>(i));
      rows.push_back(r);
    }
  }
  if (!validation_file.empty()) {
    // The same sensor and block at the seed's Table 5 attitudes, with fresh noise.
    std::vector<SampleRow> validation;
    const auto v_attitudes = paper_validation_attitudes();
    for (SessionKind s : {SessionKind::without_iron, SessionKind::with_iron})
      for (size_t i = 0; i < v_attitudes.size(); ++i) {
        SampleRow r;
        r.session = s;
        r.observation =
            sim::measure_pose(s == SessionKind::without_iron ? sensor : sensor_iron, m,
                              v_attitudes[i], noise_nT, readings, rng, static_cast<int>(i));
        validation.push_back(r);
      }
    std::ofstream out(validation_file);
    if (!(out << write_sample_csv(validation))) {
      std::cerr << "magrig-sim generate: --validation " << validation_file << ": cannot write\n";
      return 2;
    }
  }
  std::cout << "# magrig-sim generate --seed " << seed << " --schedule " << schedule
            << " --noise-nT " << noise_nT << " --readings " << readings << (raw ? " --raw" : "")
            << "\n"
            << write_sample_csv(rows);
  if (!truth_file.empty()) {
    auto session_truth = [&](const sim::SensorModel& s) {
      return nlohmann::json{{"sensor_matrix", mat(s.sensor_matrix)},
                            {"offset_nT", vec(s.offset_nT)},
                            {"matrix", mat(s.sensor_matrix.inverse())},
                            {"field_det1_nT", m.norm() * std::cbrt(s.sensor_matrix.determinant())}};
    };
    nlohmann::json t{
        {"seed", seed},
        {"field_nT", m.norm()},
        {"field_vector_nT", vec(m)},
        {"inclination_deg", site.inclination_deg},
        {"declination_deg", site.declination_deg},
        {"noise_nT", noise_nT},
        {"without_iron", session_truth(sensor)},
        {"with_iron", session_truth(sensor_iron)},
        {"iron_block",
         {{"soft_iron", mat(iron.soft_iron)}, {"hard_iron_nT", vec(iron.hard_iron_nT)}}}};
    std::ofstream out(truth_file);
    if (!(out << t.dump(2) << "\n")) {
      std::cerr << "magrig-sim generate: --truth " << truth_file << ": cannot write\n";
      return 2;
    }
  }
  return 0;
}

// Sends one control line to a running `magrig-sim serve` and prints its reply.
int control(int port, const std::vector<std::string>& words) {
  std::string line;
  for (const auto& w : words) line += (line.empty() ? "" : " ") + w;
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = htons(static_cast<uint16_t>(port));
  if (fd < 0 || ::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    std::cerr << "magrig-sim ctl: cannot connect to 127.0.0.1:" << port << ": "
              << std::strerror(errno) << "\n";
    return 2;
  }
  line += "\n";
  if (::write(fd, line.data(), line.size()) != static_cast<ssize_t>(line.size())) return 2;
  std::string reply;
  char c;
  while (::read(fd, &c, 1) == 1 && c != '\n') reply += c;
  ::close(fd);
  (reply.rfind("OK", 0) == 0 ? std::cout : std::cerr) << reply << "\n";
  return reply.rfind("OK", 0) == 0 ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"magrig-sim — magnetometer calibration rig simulator"};
  app.require_subcommand(1);
  std::uint64_t seed = 1;
  std::string schedule = "spread", truth_file;
  int poses = 18, readings = 1;
  double noise_nT = 1.0;
  sim::SiteField site;
  auto* gen =
      app.add_subcommand("generate", "write a simulated calibration data set (CSV on stdout)");
  gen->add_option("--seed", seed, "random seed (same seed, same data)")->capture_default_str();
  gen->add_option("--schedule", schedule, "spread | paper-18 | paper-validation")
      ->capture_default_str();
  gen->add_option("--poses", poses, "number of poses for the spread schedule")
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  gen->add_option("--noise-nT", noise_nT, "white noise per axis per reading")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  gen->add_option("--readings", readings, "readings averaged per pose")
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  bool raw = false;
  gen->add_flag("--raw", raw,
                "one row per reading (with its pose number) instead of one per pose with "
                "num_samples and spread_nT");
  gen->add_option("--field-nT", site.total_nT, "total field of the site")->capture_default_str();
  gen->add_option("--inclination-deg", site.inclination_deg, "inclination of the site")
      ->capture_default_str();
  gen->add_option("--declination-deg", site.declination_deg, "declination of the site")
      ->capture_default_str();
  gen->add_option("--truth", truth_file, "write the true parameters here as JSON");
  std::string validation_file;
  gen->add_option("--validation", validation_file,
                  "also write both sessions at the 9 Table 5 attitudes here (CSV)");
  sim::ServeOptions serve;
  auto* srv = app.add_subcommand(
      "serve", "run the rig: Modbus TCP turntable, HMR2300 on a pty and TCP, control port");
  srv->add_option("--seed", serve.seed, "random seed (sensor, iron block, noise)")
      ->capture_default_str();
  srv->add_option("--modbus-port", serve.modbus_port, "0 = any free port")->capture_default_str();
  srv->add_option("--magnetometer-port", serve.magnetometer_port, "0 = any free port")
      ->capture_default_str();
  srv->add_option("--ctl-port", serve.ctl_port, "0 = any free port")->capture_default_str();
  srv->add_option("--acutrol-port", serve.acutrol_port,
                  "the table as an ACUTROL3000-style SCPI controller; 0 = any free port")
      ->capture_default_str();
  srv->add_option("--modbus-rtu", serve.modbus_rtu_device,
                  "also serve Modbus RTU (unit 1, 115200 8N1) on this tty");
  srv->add_option("--noise-nT", serve.noise_nT, "white noise per axis")->capture_default_str();
  srv->add_option("--drift-nT-per-s", serve.drift_nT_per_s, "slow drift on every axis")
      ->capture_default_str();
  srv->add_option("--motion-noise-nT", serve.motion_noise_nT, "extra noise while a motor moves")
      ->capture_default_str();
  srv->add_flag("--iron", serve.iron_mounted, "start with the iron block mounted");
  std::vector<std::string> protocols;
  for (const auto& e : magrig::sim::instrument_emulators()) protocols.emplace_back(e.protocol);
  std::string protocol_list;
  for (const auto& p : protocols) protocol_list += (protocol_list.empty() ? "" : " | ") + p;
  srv->add_option("--magnetometer-protocol", serve.magnetometer_protocol, protocol_list)
      ->check(CLI::IsMember(protocols))
      ->capture_default_str();
  srv->add_option("--truth", serve.truth_file, "write the true parameters here as JSON");
  srv->add_flag("--magnetometer-stream", serve.magnetometer_stream,
                "the instrument streams from power-up, also while the table moves");
  srv->add_option("--stream-rate-hz", serve.stream_rate_hz, "lines per second when streaming")
      ->check(CLI::Range(1.0, 1000.0))
      ->capture_default_str();
  std::vector<std::string> instrument_texts;
  srv->add_option("--instrument", instrument_texts,
                  "an instrument on the fixture (repeat for several): "
                  "id=ID,protocol=P,stream,rate-hz=R,mount-deg=YAW:PITCH:ROLL,port=N,pty=0|1; "
                  "keys not given come from the --magnetometer-* options (docs/simulator.md)");
  srv->add_option("--line-buffer-s", serve.line_buffer_s,
                  "the pty's line buffers this many seconds of unread output and releases it "
                  "late, as a USB adapter behind a throttled tty does (0: off)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  srv->add_option("--mark-unsettled-nT", serve.mark_unsettled_nT,
                  "add this on x to readings taken while moving or before --mark-settle-s")
      ->capture_default_str();
  srv->add_option("--mark-settle-s", serve.mark_settle_s, "see --mark-unsettled-nT")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  srv->add_option("--power-on-rate-deg-per-s", serve.power_on_rate_deg_per_s,
                  "every axis' rate at power-on (0: the model's own)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  srv->add_option("--power-on-heartbeat-timeout-ms", serve.power_on_heartbeat_timeout_ms,
                  "the watchdog the controller starts with (0: off)")
      ->check(CLI::Range(0, 65535))
      ->capture_default_str();
  srv->add_option("--map-version", serve.map_version, "the map_version register")
      ->check(CLI::Range(0, 65535))
      ->capture_default_str();
  int ctl_port = 0;
  std::vector<std::string> ctl_words;
  auto* ctl = app.add_subcommand("ctl", "send a control command to a running magrig-sim serve");
  ctl->add_option("--port", ctl_port, "its ctl_port")->required();
  ctl->add_option("command", ctl_words,
                  "e.g. iron on | axis stuck roll | modbus timeout on | state")
      ->required();
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::cerr << "magrig-sim: " << e.what() << "\n";
    return 2;
  }
  if (*srv) {
    for (std::size_t i = 0; i < instrument_texts.size(); ++i) {
      // The --magnetometer-* options, then the instrument's own keys.
      sim::InstrumentSpec spec = sim::default_instrument(serve, i);
      if (auto why = sim::parse_instrument_spec(instrument_texts[i], &spec)) {
        std::cerr << "magrig-sim serve: --instrument " << instrument_texts[i] << ": " << *why
                  << "\n";
        return 2;
      }
      serve.instruments.push_back(spec);
    }
    return sim::serve(serve);
  }
  if (*ctl) return control(ctl_port, ctl_words);
  return generate(seed, schedule, poses, noise_nT, readings, raw, truth_file, validation_file,
                  site);
}
