//! The paper's control laws: PBVS towards the grasp, goal-feature prediction at Handover, IBVS
//! to the predicted goal, and the blend that keeps velocity continuous at the switch.

pub mod depth_validity;
pub mod feature_weights;
pub mod flying_pixels;
pub mod goal_prediction;
pub mod hand_fit;
pub mod ibvs;
pub mod kalman_axis;
pub mod object_motion;
pub mod pbvs;
pub mod table_height;
pub mod vertical_depth;

pub use goal_prediction::{goal_footprint, predict_goal_features, GoalFeature, GoalPrediction};
pub use pbvs::desired_camera_pose;
