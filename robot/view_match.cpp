#include "robot/view_match.hpp"

#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "engine/core/error.hpp"

namespace relnwm::robot {

namespace {

cv::Mat gray8(const RgbImage& img) {
  if (img.width < 16 || img.height < 16 || img.data.size() != static_cast<std::size_t>(img.width) * img.height * 3)
    throw Error("match_views: an image of " + std::to_string(img.width) + "x" + std::to_string(img.height) +
                " with " + std::to_string(img.data.size()) + " values");
  cv::Mat g(img.height, img.width, CV_8UC1);
  for (int y = 0; y < img.height; ++y)
    for (int x = 0; x < img.width; ++x) {
      const float* p = &img.data[(static_cast<std::size_t>(y) * img.width + x) * 3];
      const float v = 0.299f * p[0] + 0.587f * p[1] + 0.114f * p[2];
      g.at<std::uint8_t>(y, x) = static_cast<std::uint8_t>(std::lround(std::clamp(v, 0.0f, 1.0f) * 255));
    }
  return g;
}

}  // namespace

ViewMatch match_views(const RgbImage& a, const RgbImage& b, const ViewMatchOptions& o) {
  const cv::Mat ga = gray8(a);
  cv::Mat gb = gray8(b);
  if (gb.cols != ga.cols) {  // one scale for both (a goal photo kept smaller than the camera's frames): the zoom compares views, not resolutions
    cv::Mat scaled;
    cv::resize(gb, scaled, cv::Size(ga.cols, std::max(16, static_cast<int>(std::lround(gb.rows * double(ga.cols) / gb.cols)))), 0,
               0, gb.cols > ga.cols ? cv::INTER_AREA : cv::INTER_LINEAR);
    gb = scaled;
  }
  auto orb = cv::ORB::create(o.features, 1.2f, 8, 15, 0, 2, cv::ORB::HARRIS_SCORE, 15);
  std::vector<cv::KeyPoint> ka, kb;
  cv::Mat da, db;
  orb->detectAndCompute(ga, cv::noArray(), ka, da);
  orb->detectAndCompute(gb, cv::noArray(), kb, db);
  ViewMatch m;
  m.features_a = static_cast<int>(ka.size());
  m.features_b = static_cast<int>(kb.size());
  if (ka.size() < 2 || kb.size() < 2) return m;
  cv::BFMatcher matcher(cv::NORM_HAMMING);
  std::vector<std::vector<cv::DMatch>> knn;
  matcher.knnMatch(da, db, knn, 2);
  std::vector<cv::Point2f> pa, pb;
  for (const auto& k : knn)
    if (k.size() == 2 && k[0].distance < o.ratio * k[1].distance) {
      pa.push_back(ka[k[0].queryIdx].pt);
      pb.push_back(kb[k[0].trainIdx].pt);
    }
  m.matches = static_cast<int>(pa.size());
  if (pa.size() < 8) return m;
  std::vector<std::uint8_t> mask;
  const cv::Mat h = cv::findHomography(pb, pa, cv::RANSAC, o.ransac_px, mask, 2000, 0.995);
  if (h.empty()) return m;
  for (auto v : mask) m.inliers += v != 0;
  // where the goal view's centre lands in view a, as a bearing
  const double cx = 0.5 * gb.cols, cy = 0.5 * gb.rows;
  const double w = h.at<double>(2, 0) * cx + h.at<double>(2, 1) * cy + h.at<double>(2, 2);
  if (std::abs(w) > 1e-9) {
    const double x = (h.at<double>(0, 0) * cx + h.at<double>(0, 1) * cy + h.at<double>(0, 2)) / w;
    const double f = 0.5 * a.width / std::tan(0.5 * o.hfov_deg * M_PI / 180);
    m.yaw_rad = -std::atan((x - 0.5 * a.width) / f);  // right of centre = turn right = negative yaw
    // the local zoom there: sqrt(|det J|) of the homography's Jacobian at the centre
    const double y = (h.at<double>(1, 0) * cx + h.at<double>(1, 1) * cy + h.at<double>(1, 2)) / w;
    const double j00 = (h.at<double>(0, 0) - x * h.at<double>(2, 0)) / w, j01 = (h.at<double>(0, 1) - x * h.at<double>(2, 1)) / w;
    const double j10 = (h.at<double>(1, 0) - y * h.at<double>(2, 0)) / w, j11 = (h.at<double>(1, 1) - y * h.at<double>(2, 1)) / w;
    m.scale = std::sqrt(std::abs(j00 * j11 - j01 * j10));
    // H = K (R + t n^T / d) K^-1: the translation over the plane's distance of each decomposition
    const double fy = f, cxa = 0.5 * a.width, cya = 0.5 * a.height;
    const cv::Matx33d k(f, 0, cxa, 0, fy, cya, 0, 0, 1);
    std::vector<cv::Mat> rotations, translations, normals;
    // h maps b (goal) to a (robot): the decomposition is of the motion from the goal's camera to the robot's
    if (cv::decomposeHomographyMat(h, k, rotations, translations, normals) > 0) {
      m.baseline = 1e300;
      for (const auto& t : translations) m.baseline = std::min(m.baseline, cv::norm(t));
    }
  }
  return m;
}

}  // namespace relnwm::robot
