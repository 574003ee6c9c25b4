import cv2
import numpy as np
import pytest

from myrmb_data.sources.synthetic.geometry import Camera, box_faces, clip_polygon_near, look_at, rot_z


@pytest.fixture()
def cam():
    return Camera.looking_at([0.3, -0.4, 0.4], [0.3, 0.15, 0.0], fov_deg=55)


def test_look_at_is_a_rotation_with_forward_axis_to_target():
    eye, target = np.array([0.1, -0.3, 0.5]), np.array([0.2, 0.1, 0.0])
    R = look_at(eye, target)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    fwd = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(R[2], fwd, atol=1e-12)


def test_point_in_front_projects_inside_and_behind_does_not(cam):
    eye = -cam.R.T @ cam.t
    forward = cam.R[2]
    in_front = eye + 0.5 * forward
    behind = eye - 0.5 * forward
    uv, depth, inside = cam.project(np.stack([in_front, behind]))
    assert inside.tolist() == [True, False]
    np.testing.assert_allclose(uv[0], [64.0, 64.0], atol=1e-9)  # on the optical axis: the image centre
    assert depth[0] > 0 > depth[1]


def test_point_outside_the_field_of_view_is_not_inside(cam):
    eye = -cam.R.T @ cam.t
    sideways = eye + 0.5 * cam.R[2] + 2.0 * cam.R[0]  # far to the right of a 55 degree cone
    assert not cam.project(sideways[None])[2][0]


def test_projection_matches_opencv(cam):
    rng = np.random.default_rng(0)
    pts = rng.uniform([0.0, 0.0, 0.0], [0.6, 0.3, 0.1], size=(50, 3))
    K = np.array([[cam.f, 0, cam.centre], [0, cam.f, cam.centre], [0, 0, 1.0]])
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(pts, rvec, cam.t, K, None)
    np.testing.assert_allclose(cam.project(pts)[0], ref[:, 0], atol=1e-9)


def test_plane_homography_agrees_with_projection(cam):
    pts = np.array([[0.1, 0.1, 0.05], [0.5, 0.2, 0.05]])
    H = cam.plane_homography(0.05)
    hom = (H @ np.column_stack([pts[:, :2], np.ones(2)]).T).T
    np.testing.assert_allclose(hom[:, :2] / hom[:, 2:], cam.project(pts)[0], atol=1e-9)


def test_scaled_camera_scales_pixels(cam):
    pts = np.array([[0.3, 0.15, 0.0]])
    np.testing.assert_allclose(cam.scaled(2).project(pts)[0], 2 * cam.project(pts)[0], atol=1e-9)


def test_near_plane_clipping():
    quad = np.array([[-1, -1, -1.0], [1, -1, -1.0], [1, 1, 1.0], [-1, 1, 1.0]])
    out = clip_polygon_near(quad, near=0.01)
    assert len(out) == 4 and np.all(out[:, 2] >= 0.01 - 1e-12)
    assert len(clip_polygon_near(quad - [0, 0, 5.0])) == 0


def test_box_faces_have_outward_normals():
    R = rot_z(0.7)
    centre = np.array([0.1, 0.2, 0.3])
    faces, normals = box_faces(centre, np.array([0.1, 0.2, 0.05]), R)
    assert faces.shape == (6, 4, 3)
    for face, n in zip(faces, normals):
        assert np.dot(face.mean(axis=0) - centre, n) > 0
        # the four corners are coplanar and perpendicular to the normal
        np.testing.assert_allclose((face - face.mean(axis=0)) @ n, 0, atol=1e-12)
