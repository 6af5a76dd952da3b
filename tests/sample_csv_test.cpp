#include <gtest/gtest.h>

#include "calib/attitude.hpp"
#include "calib/sample_csv.hpp"

#include <random>

using namespace magrig;

TEST(SampleCsv, VectorFormAnyColumnOrderWithComments) {
  const std::string text =
      "# a comment\n"
      "pose,bz_nT,session,by_nT,bx_nT,yaw_deg,roll_deg,pitch_deg,extra\n"
      "0,39000.5,without_iron,-2000,25000,10,-5,20,ignored\n"
      "\n"
      "1,38000,with_iron,-1000,+26000,20,0,30,x\r\n";
  auto t = parse_sample_csv(text, "s.csv");
  ASSERT_TRUE(t) << t.error().message;
  ASSERT_EQ(t->rows.size(), 2u);
  EXPECT_TRUE(t->has_attitudes);
  EXPECT_FALSE(t->scalar_form);
  const auto& o = t->rows[0].observation;
  EXPECT_EQ(o.field_nT, Vec3(25000, -2000, 39000.5));
  EXPECT_EQ(o.attitude->yaw_deg, 10);
  EXPECT_EQ(o.attitude->pitch_deg, 20);
  EXPECT_EQ(o.attitude->roll_deg, -5);
  EXPECT_EQ(t->rows[0].session, SessionKind::without_iron);
  EXPECT_EQ(t->rows[1].session, SessionKind::with_iron);
  EXPECT_EQ(t->rows[1].line, 5);
  EXPECT_EQ(t->rows[1].observation.pose, 1);
}

TEST(SampleCsv, ScalarFormUsesPaperEquation1) {
  auto t = parse_sample_csv("phi_deg,theta_deg,total_nT\n45,15,46593\n", "t.csv");
  ASSERT_TRUE(t) << t.error().message;
  EXPECT_TRUE(t->scalar_form);
  EXPECT_TRUE(t->rows[0].observation.field_nT.isApprox(paper_eq1_vector(45, 15, 46593)));
  EXPECT_FALSE(t->rows[0].observation.attitude);
}

TEST(SampleCsv, ErrorsSayWhereAndWhy) {
  struct Bad {
    const char* text;
    const char* expect;
  };
  for (const Bad& b :
       {Bad{"bx_nT,by_nT\n1,2\n", "f.csv:1: missing column bz_nT"},
        Bad{"bx_nT,by_nT,bz_nT\n1,2,3\n1,abc,3\n",
            "f.csv:3: column by_nT: cannot read 'abc' as a number"},
        Bad{"bx_nT,by_nT,bz_nT\n1,2\n", "f.csv:2: expected 3 fields, found 2"},
        Bad{"bx_nT,by_nT,bz_nT,yaw_deg\n", "attitude needs all of"},
        Bad{"# only comments\n", "no header row"},
        Bad{"bx_nT,by_nT,bz_nT,session\n1,2,3,iron\n", "f.csv:2: column session: 'iron'"},
        Bad{"a,b\n1,2\n", "no field columns"}, Bad{"bx_nT,by_nT,bz_nT\n1,2,nan\n", "not finite"},
        Bad{"bx_nT,bx_nT,bz_nT\n", "twice"}}) {
    auto t = parse_sample_csv(b.text, "f.csv");
    ASSERT_FALSE(t) << b.text;
    EXPECT_EQ(t.error().code, Errc::bad_input);
    EXPECT_NE(t.error().message.find(b.expect), std::string::npos) << t.error().message;
  }
}

TEST(SampleCsv, WriteReadsBack) {
  SampleRow r;
  r.observation.field_nT = Vec3(1.5, -2.25, 46000.125);
  r.observation.attitude = Attitude{10, 20.5, -30};
  r.observation.num_samples = 8;
  r.observation.spread_nT = 1.25;
  r.observation.pose = 3;
  r.session = SessionKind::with_iron;
  auto t = parse_sample_csv(write_sample_csv({r}), "w.csv");
  ASSERT_TRUE(t) << t.error().message;
  const auto& o = t->rows[0].observation;
  EXPECT_EQ(o.field_nT, r.observation.field_nT);
  EXPECT_EQ(o.attitude->pitch_deg, 20.5);
  EXPECT_EQ(o.num_samples, 8);
  EXPECT_EQ(*o.spread_nT, 1.25);
  EXPECT_EQ(o.pose, 3);
  EXPECT_EQ(t->rows[0].session, SessionKind::with_iron);
}

// Found by fuzzing (tests/fuzz): rows without a pose column were written back with pose -1,
// which the reader refuses; a number wider than a fixed buffer was cut off mid-line; and a huge
// pose was converted to int (undefined behaviour).
TEST(SampleCsv, WriteReadsBackWithoutPosesAndWithHugeNumbers) {
  auto t = parse_sample_csv("bx_nT,by_nT,bz_nT\n1,2,3\n8.5e120,-2,4\n", "p.csv");
  ASSERT_TRUE(t) << t.error().message;
  auto again = parse_sample_csv(write_sample_csv(t->rows), "again.csv");
  ASSERT_TRUE(again) << again.error().message;
  ASSERT_EQ(again->rows.size(), 2u);
  EXPECT_EQ(again->rows[0].observation.pose, -1);
  EXPECT_NEAR(again->rows[1].observation.field_nT.x() / 8.5e120, 1.0, 1e-12);
  EXPECT_EQ(again->rows[1].observation.field_nT.z(), 4.0);
}

TEST(SampleCsv, PoseAndSampleCountOutOfRangeAreErrors) {
  auto pose = parse_sample_csv("bx_nT,by_nT,bz_nT,pose\n1,2,3,1e300\n", "p.csv");
  ASSERT_FALSE(pose);
  EXPECT_EQ(pose.error().message, "p.csv:2: column pose: must be a whole number 0–1000000");
  auto n = parse_sample_csv("bx_nT,by_nT,bz_nT,num_samples\n1,2,3,1e19\n", "p.csv");
  ASSERT_FALSE(n);
  EXPECT_NE(n.error().message.find("column num_samples"), std::string::npos);
}

TEST(SampleCsv, GarbageNeverCrashesAndAlwaysExplains) {
  // Deterministic random bytes and mutated valid files: each parse either succeeds or returns a
  // bad_input error with a message (the sanitizer build checks there is no undefined behaviour).
  std::mt19937_64 rng(77);
  const std::string valid =
      "bx_nT,by_nT,bz_nT,yaw_deg,pitch_deg,roll_deg\n1,2,3,4,5,6\n7,8,9,10,11,12\n";
  std::uniform_int_distribution<int> byte(0, 255), pos(0, static_cast<int>(valid.size()) - 1);
  for (int trial = 0; trial < 2000; ++trial) {
    std::string text = valid;
    if (trial % 2) {
      for (int k = 0; k < 1 + trial % 5; ++k)
        text[static_cast<size_t>(pos(rng))] = static_cast<char>(byte(rng));
    } else {
      text.assign(static_cast<size_t>(trial % 97), '\0');
      for (char& c : text) c = static_cast<char>(byte(rng));
    }
    auto t = parse_sample_csv(text, "g.csv");
    if (!t) {
      EXPECT_EQ(t.error().code, Errc::bad_input);
      EXPECT_EQ(t.error().message.rfind("g.csv", 0), 0u) << t.error().message;
    }
  }
}
